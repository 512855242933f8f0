"""Target corners from images: SIFT + FLANN ratio test + RANSAC homography, and a fast LK tracking mode.

The target's four top-face corners in the image are the reference image's corners mapped through the
homography H (reference pixels -> image pixels). ``TargetDetector.detect`` runs SIFT on every call;
``TargetTracker.update`` runs SIFT once, then follows the inlier points with pyramidal Lucas-Kanade optical
flow (forward-backward checked), re-estimating H from the tracked points' reference coordinates, and falls
back to SIFT when too few points survive or the homography degrades.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from servoplan.contract.errors import InvalidRequest

#: detection statuses
OK, LOST, DEGENERATE = "OK", "LOST", "DEGENERATE"


@dataclass(frozen=True)
class FeatureOptions:
    """Options of the detector and tracker.

    Parameters
    ----------
    ratio : float
        Lowe's ratio-test threshold, in (0, 1] (default 0.75).
    min_inliers : int
        Fewest RANSAC inliers for a usable homography, in [4, 1000] (default 15).
    ransac_px : float
        RANSAC reprojection threshold, in pixels, in (0, 20] (default 3.0).
    max_features : int
        SIFT features kept per image (0 = all), in [0, 100000] (default 0).
    min_area_px : float
        Smallest accepted area of the corner quadrilateral, in pixels², in [0, 1e7] (default 100).
    max_condition : float
        Largest accepted condition number of the normalised H, in [10, 1e12] (default 1e6).
    track_min_points : int
        The tracker re-runs SIFT when fewer points survive, in [4, 10000] (default 40).
    track_max_fb_px : float
        Forward-backward LK error above which a point is dropped, in pixels, in (0, 10] (default 1.0).
    redetect_every : int
        Force a SIFT re-detection every so many tracked frames (0 = never), in [0, 100000] (default 0).
    track_max_points : int
        Most points the tracker follows (an even subset of the SIFT inliers), in [4, 100000] (default 150).
    roi_margin_px : float
        Margin around the last corners' bounding box within which the tracker's re-detection runs SIFT, in
        pixels, in [0, 10000] (default 40).
    """

    ratio: float = 0.75
    min_inliers: int = 15
    ransac_px: float = 3.0
    max_features: int = 0
    min_area_px: float = 100.0
    max_condition: float = 1e6
    track_min_points: int = 40
    track_max_fb_px: float = 1.0
    redetect_every: int = 0
    track_max_points: int = 150
    roi_margin_px: float = 40.0

    def __post_init__(self) -> None:
        ranges = {
            "ratio": (1e-3, 1.0), "min_inliers": (4, 1000), "ransac_px": (1e-3, 20.0), "max_features": (0, 100000),
            "min_area_px": (0.0, 1e7), "max_condition": (10.0, 1e12), "track_min_points": (4, 10000),
            "track_max_fb_px": (1e-3, 10.0), "redetect_every": (0, 100000), "track_max_points": (4, 100000),
            "roi_margin_px": (0.0, 10000.0),
        }
        for name, (lo, hi) in ranges.items():
            v = getattr(self, name)
            if not isinstance(v, int | float) or not np.isfinite(v) or not lo <= v <= hi:
                raise InvalidRequest(f"must be in [{lo}, {hi}]", field=f"features.{name}")


@dataclass
class Detection:
    """The result of one perception step.

    ``status`` OK / LOST (too few matches) / DEGENERATE (an H that is not a plausible view); ``corners``
    (4, 2) pixels (NaN unless OK); ``H`` (3, 3) reference -> image (None unless OK); ``ref_points``,
    ``image_points`` (k, 2) the inlier correspondences; ``mode`` ``sift`` or ``track``; ``time_s``.
    """

    status: str
    corners: np.ndarray
    H: np.ndarray | None = None
    ref_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    image_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    matches: int = 0
    mode: str = "sift"
    time_s: float = 0.0
    message: str = ""

    @property
    def ok(self) -> bool:
        """Whether the corners are usable."""
        return self.status == OK


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def _quad_ok(corners: np.ndarray, min_area: float) -> tuple[bool, str]:
    """A convex, consistently oriented quadrilateral of reasonable area."""
    if not np.all(np.isfinite(corners)):
        return False, "non-finite corners"
    d = np.roll(corners, -1, axis=0) - corners
    cross = d[:, 0] * np.roll(d, -1, axis=0)[:, 1] - d[:, 1] * np.roll(d, -1, axis=0)[:, 0]
    if not (np.all(cross > 0) or np.all(cross < 0)):
        return False, "corner quadrilateral is not convex"
    x, y = corners[:, 0], corners[:, 1]
    area = 0.5 * abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))
    if area < min_area:
        return False, f"corner quadrilateral too small ({area:.0f} px²)"
    return True, ""


class TargetDetector:
    """SIFT matching of the camera image against the reference image of the target's top face.

    Parameters
    ----------
    reference : ndarray
        The reference image (H, W[, 3]) uint8 (the texture printed on the top face).
    ref_corners : ndarray, shape (4, 2)
        The reference pixels of the 4 top-face corners, in the order the caller wants them back.
    options : FeatureOptions, optional
    """

    def __init__(self, reference: np.ndarray, ref_corners: np.ndarray, options: FeatureOptions | None = None) -> None:
        self.options = options or FeatureOptions()
        self.ref_corners = np.asarray(ref_corners, dtype=float).reshape(4, 2)
        self._sift = cv2.SIFT_create(nfeatures=self.options.max_features)
        gray = _gray(np.asarray(reference))
        kp, desc = self._sift.detectAndCompute(gray, None)
        if desc is None or len(kp) < self.options.min_inliers:
            raise ValueError("the reference image has too few SIFT features")
        self.ref_keypoints = np.array([k.pt for k in kp], dtype=np.float32)
        self._ref_desc = desc
        self._flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 48})
        self._flann.add([desc])
        self._flann.train()

    def homography_check(self, H: np.ndarray | None) -> tuple[str, np.ndarray, str]:
        """(status, corners (4, 2), message) of a candidate reference -> image homography."""
        nan = np.full((4, 2), np.nan)
        if H is None or not np.all(np.isfinite(H)):
            return DEGENERATE, nan, "no homography"
        sv = np.linalg.svd(H / np.cbrt(np.linalg.det(H)) if abs(np.linalg.det(H)) > 1e-18 else H, compute_uv=False)
        if sv[-1] <= 0 or sv[0] / sv[-1] > self.options.max_condition:
            return DEGENERATE, nan, "ill-conditioned homography"
        c = np.hstack([self.ref_corners, np.ones((4, 1))]) @ H.T
        if np.any(c[:, 2] <= 1e-9 * np.abs(c[:, :2]).max()) or np.any(np.sign(c[:, 2]) != np.sign(c[0, 2])):
            return DEGENERATE, nan, "corners map behind the camera"
        corners = c[:, :2] / c[:, 2:3]
        ok, msg = _quad_ok(corners, self.options.min_area_px)
        if not ok:
            return DEGENERATE, nan, msg
        return OK, corners, ""

    def detect(self, image: np.ndarray, roi: np.ndarray | None = None) -> Detection:
        """SIFT + ratio test + RANSAC homography on one image.

        ``roi`` (k, 2) pixels, optional: look for features only inside this polygon grown by ``roi_margin_px``
        (the tracker passes the last corners; cuts the SIFT cost roughly by the area ratio).
        """
        t0 = time.perf_counter()
        gray = _gray(np.asarray(image))
        off = np.zeros(2, np.float32)
        if roi is not None and np.all(np.isfinite(roi)):
            m = self.options.roi_margin_px
            x0, y0 = np.maximum(np.floor(roi.min(axis=0) - m), 0).astype(int)
            x1, y1 = np.ceil(roi.max(axis=0) + m).astype(int)
            x1, y1 = min(x1, gray.shape[1] - 1), min(y1, gray.shape[0] - 1)
            if x1 - x0 > 32 and y1 - y0 > 32:
                gray = gray[y0:y1 + 1, x0:x1 + 1]  # SIFT on the crop only; keypoints shifted back below
                off = np.array([x0, y0], np.float32)
        kp, desc = self._sift.detectAndCompute(gray, None)
        nan = np.full((4, 2), np.nan)
        if desc is None or len(kp) < 2:
            return Detection(LOST, nan, message="no features in the image", time_s=time.perf_counter() - t0)
        pairs = self._flann.knnMatch(desc, k=2)
        good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < self.options.ratio * m[1].distance]
        if len(good) < self.options.min_inliers:
            return Detection(LOST, nan, matches=len(good), message=f"only {len(good)} matches",
                             time_s=time.perf_counter() - t0)
        ref = self.ref_keypoints[[m.trainIdx for m in good]]
        img = np.array([kp[m.queryIdx].pt for m in good], dtype=np.float32) + off
        H, mask = cv2.findHomography(ref, img, cv2.RANSAC, self.options.ransac_px, maxIters=2000, confidence=0.999)
        inl = mask.ravel().astype(bool) if mask is not None else np.zeros(len(good), bool)
        if H is None or inl.sum() < self.options.min_inliers:
            return Detection(LOST, nan, matches=len(good), message=f"only {int(inl.sum())} RANSAC inliers",
                             time_s=time.perf_counter() - t0)
        # refine on the inliers with least squares
        H2, _ = cv2.findHomography(ref[inl], img[inl], 0)
        H = H2 if H2 is not None else H
        status, corners, msg = self.homography_check(H)
        return Detection(status, corners, H if status == OK else None, ref[inl].astype(float), img[inl].astype(float),
                         matches=len(good), mode="sift", time_s=time.perf_counter() - t0, message=msg)


class TargetTracker:
    """SIFT once, then Lucas-Kanade tracking of the inlier points with SIFT re-detection on degradation."""

    def __init__(self, detector: TargetDetector, options: FeatureOptions | None = None) -> None:
        self.detector = detector
        self.options = options or detector.options
        self._prev: np.ndarray | None = None
        self._pts: np.ndarray | None = None  # (k, 1, 2) float32 image points
        self._ref: np.ndarray | None = None  # (k, 2) their reference coordinates
        self._since = 0
        self._corners: np.ndarray | None = None
        self.sift_calls = 0
        self.track_calls = 0

    def reset(self) -> None:
        """Forget the tracked points (the next update runs SIFT)."""
        self._prev = self._pts = self._ref = None

    def _from_sift(self, gray: np.ndarray) -> Detection:
        self.sift_calls += 1
        roi = self._corners if self._pts is not None else None
        det = self.detector.detect(gray, roi)
        if not det.ok and roi is not None:
            det = self.detector.detect(gray)
        if det.ok:
            n = len(det.image_points)
            idx = np.unique(np.linspace(0, n - 1, min(n, self.options.track_max_points)).astype(int))
            self._prev = gray
            self._pts = det.image_points[idx].astype(np.float32).reshape(-1, 1, 2)
            self._ref = det.ref_points[idx].copy()
            self._corners = det.corners.copy()
            self._since = 0
        else:
            self.reset()
        return det

    def update(self, image: np.ndarray) -> Detection:
        """Corners in this frame: tracked from the previous one when possible, else SIFT."""
        t0 = time.perf_counter()
        gray = _gray(np.asarray(image))
        opt = self.options
        if self._pts is None or (opt.redetect_every and self._since >= opt.redetect_every):
            return self._from_sift(gray)
        lk = {"winSize": (15, 15), "maxLevel": 2,
              "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)}
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(self._prev, gray, self._pts, None, **lk)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(gray, self._prev, nxt, None, **lk)
        fb = np.linalg.norm((back - self._pts).reshape(-1, 2), axis=1)
        keep = (st.ravel() == 1) & (st2.ravel() == 1) & (fb < opt.track_max_fb_px)
        if keep.sum() < opt.track_min_points:
            det = self._from_sift(gray)
            det.time_s = time.perf_counter() - t0
            return det
        ref, img = self._ref[keep], nxt[keep].reshape(-1, 2)
        H, mask = cv2.findHomography(ref, img, cv2.RANSAC, opt.ransac_px)
        inl = mask.ravel().astype(bool) if mask is not None else np.zeros(len(ref), bool)
        if H is None or inl.sum() < opt.track_min_points:
            det = self._from_sift(gray)
            det.time_s = time.perf_counter() - t0
            return det
        H2, _ = cv2.findHomography(ref[inl], img[inl], 0)
        H = H2 if H2 is not None else H
        status, corners, msg = self.detector.homography_check(H)
        if status != OK:
            det = self._from_sift(gray)
            det.time_s = time.perf_counter() - t0
            return det
        self.track_calls += 1
        self._prev = gray
        self._pts = img[inl].astype(np.float32).reshape(-1, 1, 2)
        self._ref = ref[inl]
        self._corners = corners.copy()
        self._since += 1
        return Detection(OK, corners, H, ref[inl].astype(float), img[inl].astype(float), matches=int(keep.sum()),
                         mode="track", time_s=time.perf_counter() - t0)

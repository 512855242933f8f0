"""Planar homography decomposition (Malis & Vargas 2007) and per-corner depth that stays right near the goal.

Convention: the target plane seen from the *desired* (reference) view satisfies ``n*ᵀ X* = d*`` (n* a unit
normal in the desired camera frame, pointing from the camera towards the plane, d* > 0 its distance). A point
moves to the current camera frame as ``X = R X* + t``, so normalised image points obey
``m ∝ G m*`` with the Euclidean homography ``G = R + t n*ᵀ / d*``. With G scaled so that its middle singular
value is 1 (Malis-Vargas) and its sign so that depths are positive, each plane point has
``X = Z* G m*``, hence the depth ``Z = Z* (G m*)_3``: exact for any motion, including t → 0 where the
decomposition into (R, t, n) becomes ambiguous.

``DecompositionDepth`` is the paper's way (Malis & Vargas): decompose G each frame, keep the physically valid
solutions (reference points in front of both cameras), keep the one consistent with the previous frame (the
plane normal n* is fixed in the reference frame), and read each corner's depth off the plane (n, d) in the
current frame, d* scaled by the reference depths Z*. ``plane_pose`` is the pose of a plane of known size from
its image homography (the reference view measured from an image).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class HomographySolution:
    """One decomposition: rotation ``R`` (3, 3) current <- desired, ``t_over_d`` (3,) = t / d*, normal ``n`` (3,)."""

    R: np.ndarray
    t_over_d: np.ndarray
    n: np.ndarray


def _check(name: str, a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr


def euclidean_homography(H_px: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The normalised-coordinate homography ``K⁻¹ H K`` scaled to a unit middle singular value, shape (3, 3).

    The sign is not fixed here (see ``corner_depths``).
    """
    H_px = _check("H_px", H_px, (3, 3))
    K = _check("K", K, (3, 3))
    G = np.linalg.inv(K) @ H_px @ K
    s = np.linalg.svd(G, compute_uv=False)
    return G / s[1]


def corner_depths(G: np.ndarray, m_star: np.ndarray, Z_star: np.ndarray) -> np.ndarray:
    """Depths (N,) in the current view of plane points seen at normalised ``m_star`` (N, 2) with depths ``Z_star``.

    ``G`` is the Euclidean homography desired -> current (any scale; it is normalised here). Uses
    ``Z = Z* (Ĝ m*)_3`` with Ĝ = G / σ₂(G), signed so that the depths are positive.
    """
    G = _check("G", G, (3, 3))
    m = np.asarray(m_star, dtype=float).reshape(-1, 2)
    Zs = np.asarray(Z_star, dtype=float).reshape(-1)
    if Zs.shape[0] != m.shape[0]:
        raise ValueError(f"Z_star must have shape ({m.shape[0]},), got {Zs.shape}")
    Gn = G / np.linalg.svd(G, compute_uv=False)[1]
    w = (np.hstack([m, np.ones((len(m), 1))]) @ Gn.T)[:, 2]
    if np.sum(w) < 0:
        w = -w
    return Zs * w


def _unit_middle(G: np.ndarray, m_star: np.ndarray | None) -> np.ndarray:
    """G scaled to a unit middle singular value, signed so that the reference points keep a positive depth
    ((G m*)_3 > 0 summed over them; without points: det(G) > 0, the camera on the plane's side it started on)."""
    Gn = G / np.linalg.svd(G, compute_uv=False)[1]
    if m_star is not None:
        w = (np.hstack([m_star, np.ones((len(m_star), 1))]) @ Gn.T)[:, 2]
        return Gn if np.sum(w) >= 0 else -Gn
    return Gn if np.linalg.det(Gn) >= 0 else -Gn


def decompose(G: np.ndarray, m_star: np.ndarray | None = None) -> list[HomographySolution]:
    """All (R, t/d*, n) solutions of a Euclidean homography (normalised coordinates, identity intrinsics).

    The analytical decomposition of Ma, Soatto, Kosecka and Sastry (*An Invitation to 3-D Vision*, algorithm 5.2),
    on G scaled to a unit middle singular value (any scale and sign in): with ``GᵀG = V diag(σ₁², 1, σ₃²) Vᵀ``,
    the two unit vectors ``u± = (√(1 - σ₃²) v₁ ± √(σ₁² - 1) v₃) / √(σ₁² - σ₃²)`` whose length G preserves give
    ``R = [G v₂, G u, G v₂ × G u] [v₂, u, v₂ × u]ᵀ``, ``n = v₂ × u``, ``t/d* = (G - R) n``, and each with ``-n``,
    ``-t``: four solutions. (OpenCV's ``decomposeHomographyMat`` returns NaN when rounding makes one of its minors
    slightly negative, e.g. for a translation along x with a roll about x.) Without translation (σ₁ = σ₃) the
    normal is unobservable: one solution, R = Ĝ, t = 0, n = (0, 0, 1).

    With ``m_star`` (N, 2), only the solutions that keep those reference points in front of the plane
    (``n · m* > 0`` for each: positive depth) are kept, as OpenCV's visibility filter does. The plane normal
    ``n`` points from the camera towards the plane.
    """
    G = _check("G", G, (3, 3))
    m = None if m_star is None else np.asarray(m_star, dtype=float).reshape(-1, 2)
    Gn = _unit_middle(G, m)
    _, s, Vt = np.linalg.svd(Gn.T @ Gn)  # eigenvalues s1 >= s2 = 1 >= s3 of GᵀG
    V = Vt.T
    if V[:, 0] @ np.cross(V[:, 1], V[:, 2]) < 0:
        V[:, 2] = -V[:, 2]
    s1, s3 = float(s[0]), float(s[2])
    if s1 - s3 < 1e-12:
        U, _, Wt = np.linalg.svd(Gn)
        R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Wt)]) @ Wt
        sols = [HomographySolution(R, np.zeros(3), np.array([0.0, 0.0, 1.0]))]
    else:
        v1, v2, v3 = V[:, 0], V[:, 1], V[:, 2]
        a, b, c = np.sqrt(max(1.0 - s3, 0.0)), np.sqrt(max(s1 - 1.0, 0.0)), np.sqrt(s1 - s3)
        sols = []
        for u in ((a * v1 + b * v3) / c, (a * v1 - b * v3) / c):
            Gv, Gu = Gn @ v2, Gn @ u
            R = np.column_stack([Gv, Gu, np.cross(Gv, Gu)]) @ np.column_stack([v2, u, np.cross(v2, u)]).T
            n = np.cross(v2, u)
            t = (Gn - R) @ n
            sols += [HomographySolution(R, t, n), HomographySolution(R.copy(), -t, -n)]
    if m is None:
        return sols
    mh = np.hstack([m, np.ones((len(m), 1))])
    return [sol for sol in sols if np.all(mh @ sol.n > 0)]


def physical_solution(solutions: list[HomographySolution], n_expected: np.ndarray) -> HomographySolution | None:
    """The solution whose plane normal is closest to the known one (e.g. (0, 0, 1) for a camera facing the plane)."""
    n_expected = _check("n_expected", n_expected, (3,))
    if not solutions:
        return None
    return max(solutions, key=lambda s: float(s.n @ n_expected))


def pose_from_homography(G: np.ndarray, m_star: np.ndarray, n_expected: np.ndarray, d_star: float,
                         ) -> tuple[np.ndarray, np.ndarray] | None:
    """(R, t) current <- desired from the physical decomposition, t in metres (``d_star`` the plane distance)."""
    sol = physical_solution(decompose(G, m_star), n_expected)
    if sol is None:
        return None
    return sol.R, sol.t_over_d * float(d_star)


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad) of a rotation matrix (3, 3)."""
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def plane_pose(H_px: np.ndarray, K: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) camera <- plane frame from the homography ``H_px`` (3, 3) mapping pattern pixels to image pixels.

    ``A`` (3, 3) maps pattern pixels to metric plane coordinates (X, Y, 1) (the target's known size), ``K`` the
    intrinsics. ``K⁻¹ H A⁻¹ ∝ [r₁ r₂ t]`` (Zhang's planar pose): scaled by the mean length of its first two
    columns, signed so that the plane lies in front of the camera (t_z > 0); R is the nearest rotation to
    [r₁ r₂ r₁×r₂].
    """
    H_px = _check("H_px", H_px, (3, 3))
    M = np.linalg.inv(_check("K", K, (3, 3))) @ H_px @ np.linalg.inv(_check("A", A, (3, 3)))
    lam = 0.5 * (np.linalg.norm(M[:, 0]) + np.linalg.norm(M[:, 1]))
    if not np.isfinite(lam) or lam <= 0:
        raise ValueError("degenerate homography")
    M = M / lam
    if M[2, 2] < 0:
        M = -M
    Q = np.column_stack([M[:, 0], M[:, 1], np.cross(M[:, 0], M[:, 1])])
    U, _, Vt = np.linalg.svd(Q)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return R, M[:, 2].copy()


@dataclass
class PlaneEstimate:
    """One frame of ``DecompositionDepth``: the kept solution, the current plane (``n_cur``, ``d_cur`` m), the
    number of solutions before and after the visibility filter, and whether the normal was observable."""

    solution: HomographySolution
    n_cur: np.ndarray
    d_cur: float
    candidates: int
    valid: int
    observable: bool


class DecompositionDepth:
    """Corner depths from the Malis-Vargas decomposition, one solution kept consistent from frame to frame.

    Parameters
    ----------
    m_star : ndarray, shape (N, 2)
        The reference corners (normalised coordinates).
    Z_star : ndarray, shape (N,)
        Their depths in the reference view (m): the scale of the plane distance ``d* = mean Z*ᵢ (n·m*ᵢ)``.
    n_prior : ndarray, shape (3,), optional
        The reference view's plane normal (camera towards the plane) when it is known (the reference measured
        from an image or taught): it picks the first frame's solution. Without it the first frame keeps the
        solution of smallest rotation.
    min_parallax : float
        Below this ``‖t‖ / d*`` (default 0.02) a frame's normal is not observable (near a pure rotation the
        decomposition's normal is noise) and does not update the estimate.

    Each call: decompose Ĝ (reference -> current), keep the solutions with every reference point in front of
    the reference camera (``n·m* > 0``) and of the current one (positive depths), and keep the one whose normal
    is closest to the running estimate (the normal is fixed in the reference frame; first frame: the prior, or
    the smallest rotation). The running estimate ``n̂`` is the mean of the kept normals weighted by
    ``(‖t‖/d*)²`` (their observability; frames below ``min_parallax`` do not count). Then the kept solution's
    rotation with ``n̂``: ``t/d* = (Ĝ − R) n̂``, the plane in the current frame ``n = R n̂``,
    ``d = d* (1 + n·t/d*)`` and each current corner's depth ``Z = d / (n·m)``. Without noise every step is exact.
    """

    def __init__(self, m_star: np.ndarray, Z_star: np.ndarray, n_prior: np.ndarray | None = None,
                 min_parallax: float = 0.02) -> None:
        self.m_star = np.asarray(m_star, dtype=float).reshape(-1, 2)
        self.Z_star = np.asarray(Z_star, dtype=float).reshape(-1)
        if self.Z_star.shape != (len(self.m_star),) or not np.all(self.Z_star > 0):
            raise ValueError(f"Z_star must be ({len(self.m_star)},) positive depths, got {self.Z_star.shape}")
        self.n_prior = None if n_prior is None else _check("n_prior", n_prior, (3,)) / np.linalg.norm(n_prior)
        if not 0 <= min_parallax < 1:
            raise ValueError("min_parallax must be in [0, 1)")
        self.min_parallax = float(min_parallax)
        self._n_sum = np.zeros(3)
        self.last: PlaneEstimate | None = None

    def reset(self) -> None:
        """Forget the estimated normal (back to the prior)."""
        self._n_sum = np.zeros(3)
        self.last = None

    @property
    def normal(self) -> np.ndarray | None:
        """The running estimate n̂ (3,) of the reference plane's normal, else the prior (None without either)."""
        nrm = float(np.linalg.norm(self._n_sum))
        if nrm > 0:
            return self._n_sum / nrm
        return None if self.n_prior is None else self.n_prior.copy()

    def _mh_star(self) -> np.ndarray:
        return np.hstack([self.m_star, np.ones((len(self.m_star), 1))])

    def _front(self, sol: HomographySolution) -> bool:
        """Every reference point in front of both cameras: n·m* > 0 and (R m* + (t/d*)(n·m*))_3 > 0."""
        mh = self._mh_star()
        nm = mh @ sol.n
        if np.any(nm <= 0):
            return False
        cur = mh @ sol.R.T + np.outer(nm, sol.t_over_d)  # ∝ current points (scale d* / (n·m*) > 0)
        return bool(np.all(cur[:, 2] > 0))

    def estimate(self, G: np.ndarray) -> PlaneEstimate | None:
        """The kept solution and current plane for the Euclidean homography ``G`` reference -> current (any scale;
        normalised coordinates); None when no solution passes the visibility tests."""
        G = _check("G", G, (3, 3))
        Gn = _unit_middle(G, self.m_star)
        sols = decompose(Gn)
        valid = [s for s in sols if self._front(s)]
        if not valid:
            return None
        ref = self.normal
        if ref is None:
            sol = min(valid, key=lambda c: (rotation_angle(c.R), -float(c.n[2])))
        else:
            sol = max(valid, key=lambda c: (round(float(c.n @ ref), 9), -rotation_angle(c.R)))
        parallax = float(np.linalg.norm(sol.t_over_d))
        observable = len(sols) > 1 and parallax >= self.min_parallax
        if observable:
            self._n_sum += parallax**2 * sol.n
        n = self.normal
        if n is None:  # not observable and nothing known: a fronto-parallel plane
            n = np.array([0.0, 0.0, 1.0])
        kept = HomographySolution(sol.R, (Gn - sol.R) @ n, n)
        n_cur = kept.R @ n
        d_star = float(np.mean(self.Z_star * (self._mh_star() @ n)))
        d_cur = d_star * (1.0 + float(n_cur @ kept.t_over_d))
        self.last = PlaneEstimate(kept, n_cur, d_cur, len(sols), len(valid), observable)
        return self.last

    def depths(self, G: np.ndarray, m: np.ndarray) -> np.ndarray | None:
        """Depths (N,) of the current corners ``m`` (N, 2) (normalised) for the homography ``G`` reference ->
        current; None when no solution is physically valid or a corner's ray misses the plane."""
        est = self.estimate(G)
        if est is None:
            return None
        mc = np.asarray(m, dtype=float).reshape(-1, 2)
        w = np.hstack([mc, np.ones((len(mc), 1))]) @ est.n_cur
        if est.d_cur <= 0 or np.any(w <= 1e-9):
            return None
        return est.d_cur / w

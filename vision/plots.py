"""The paper's servo figures from a ``ServoResult``: frames with matches (Fig. 12), feature trajectories in the
image (Fig. 13), joint velocities (Fig. 14) and feature error (Fig. 15), plus the camera twist."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

_CORNER_COLOURS = ["tab:red", "tab:green", "tab:blue", "tab:orange"]


def _time_axis(res: Any, n: int) -> np.ndarray:
    rate = float(res.summary.get("rate_hz", 30.0) or 30.0)
    return np.arange(n) / rate


def plot_feature_trajectories(res: Any, path: Path, width: int = 640, height: int = 480) -> Path:
    """Fig. 13: the four corners' paths in the image (measured), start (o) and desired (x) positions."""
    c = np.asarray(res.log.corners_px, float)
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    for i in range(4):
        col = _CORNER_COLOURS[i]
        if len(c):
            ax.plot(c[:, i, 0], c[:, i, 1], "-", color=col, lw=1.2, label=f"corner {i + 1}")
            first = np.nonzero(np.isfinite(c[:, i, 0]))[0]
            if first.size:
                ax.plot(c[first[0], i, 0], c[first[0], i, 1], "o", color=col, mfc="none")
        ax.plot(res.desired_px[i, 0], res.desired_px[i, 1], "x", color=col, ms=9, mew=2)
    ax.set_xlim(0, width)
    ax.set_ylim(height, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title("Feature trajectories in the image (o start, x desired)")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_joint_velocities(res: Any, path: Path) -> Path:
    """Fig. 14: commanded joint velocities (rad/s) over time; the camera twist for a free camera."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    if res.log.qd:
        qd = np.asarray(res.log.qd)
        t = _time_axis(res, len(qd))
        for j in range(qd.shape[1]):
            ax.plot(t, qd[:, j], label=f"q{j + 1}")
        ax.set_ylabel("joint velocity (rad/s)")
        ax.set_title("Joint velocities")
    else:
        v = np.asarray(res.log.v_cam).reshape(-1, 6)
        t = _time_axis(res, len(v))
        for j, name in enumerate(["vx", "vy", "vz", "wx", "wy", "wz"]):
            ax.plot(t, v[:, j], label=name)
        ax.set_ylabel("camera twist (m/s, rad/s)")
        ax.set_title("Camera velocity (free-flying camera)")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("time (s)")
    ax.legend(ncol=3, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_camera_velocity(res: Any, path: Path) -> Path:
    """The applied camera twist (camera frame) over time."""
    v = np.asarray(res.log.v_cam).reshape(-1, 6)
    t = _time_axis(res, len(v))
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.4, 4.8), sharex=True)
    for j, name in enumerate(["vx", "vy", "vz"]):
        a1.plot(t, v[:, j], label=name)
    for j, name in enumerate(["wx", "wy", "wz"]):
        a2.plot(t, v[:, 3 + j], label=name)
    a1.set_ylabel("m/s")
    a2.set_ylabel("rad/s")
    a2.set_xlabel("time (s)")
    a1.legend(ncol=3, fontsize=8)
    a2.legend(ncol=3, fontsize=8)
    a1.set_title("Camera twist (camera frame)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_feature_error(res: Any, path: Path) -> Path:
    """Fig. 15: per-coordinate feature error s − s* (px) and the mean corner distance over time."""
    c = np.asarray(res.log.corners_px, float)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True)
    if len(c):
        t = _time_axis(res, len(c))
        e = c - res.desired_px[None]
        for i in range(4):
            a1.plot(t, e[:, i, 0], "-", color=_CORNER_COLOURS[i], lw=1, label=f"u{i + 1}")
            a1.plot(t, e[:, i, 1], "--", color=_CORNER_COLOURS[i], lw=1, label=f"v{i + 1}")
        a2.semilogy(t, np.asarray(res.log.error_px, float), "k-")
    a1.axhline(0, color="k", lw=0.5)
    a1.set_ylabel("s − s* (px)")
    a1.legend(ncol=4, fontsize=7)
    a1.set_title("Feature error")
    a2.set_ylabel("mean corner error (px)")
    a2.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def draw_matches(frame: Any, reference: np.ndarray | None, desired_px: np.ndarray, max_lines: int = 40) -> np.ndarray:
    """One Fig. 12 panel: the reference image beside the camera frame, inlier matches, detected and desired corners.

    ``frame`` is a ``KeptFrame`` (its image at half resolution).
    """
    img = frame.image if frame.image.ndim == 3 else cv2.cvtColor(frame.image, cv2.COLOR_GRAY2BGR)
    img = img.copy()
    s = float(getattr(frame, "scale", 0.5))
    if reference is not None:
        ref = reference if reference.ndim == 3 else cv2.cvtColor(reference, cv2.COLOR_GRAY2BGR)
        rs = img.shape[0] / ref.shape[0]
        ref_small = cv2.resize(ref, None, fx=rs, fy=rs, interpolation=cv2.INTER_AREA)
    else:
        rs = 1.0
        ref_small = np.zeros((img.shape[0], 0, 3), np.uint8)
    off = ref_small.shape[1]
    canvas = np.hstack([ref_small, img])
    n = len(frame.ref_points)
    if n and reference is not None:
        idx = np.linspace(0, n - 1, min(n, max_lines)).astype(int)
        for i in idx:
            a = tuple(int(v) for v in frame.ref_points[i] * rs)
            b = (int(frame.image_points[i][0] * s) + off, int(frame.image_points[i][1] * s))
            cv2.line(canvas, a, b, (0, 255, 255), 1, cv2.LINE_AA)
    if np.all(np.isfinite(frame.corners)):
        quad = (frame.corners * s + [off, 0]).astype(np.int32)
        cv2.polylines(canvas, [quad], True, (0, 255, 0), 2, cv2.LINE_AA)
    for p in desired_px:
        q = (int(p[0] * s) + off, int(p[1] * s))
        cv2.drawMarker(canvas, q, (0, 0, 255), cv2.MARKER_CROSS, 10, 2)
    cv2.putText(canvas, f"k={frame.iteration}", (off + 5, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
    return canvas


def plot_frame_strip(res: Any, path: Path, panels: int = 6) -> Path | None:
    """Fig. 12: ``panels`` evenly spaced camera frames with matches drawn, as a 2 x 3 grid (None without frames)."""
    frames = res.frames
    if not frames:
        return None
    idx = np.unique(np.linspace(0, len(frames) - 1, min(panels, len(frames))).astype(int))
    tiles = [draw_matches(frames[i], res.reference_image, res.desired_px) for i in idx]
    cols = 3 if len(tiles) > 3 else len(tiles)
    rows = int(np.ceil(len(tiles) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5.0 * cols, 2.2 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for k, (ax, tile) in enumerate(zip(axes.ravel(), tiles, strict=False)):
        ax.imshow(cv2.cvtColor(tile, cv2.COLOR_BGR2RGB))
        ax.set_title(f"({chr(97 + k)}) iteration {frames[idx[k]].iteration}", fontsize=9)
    fig.suptitle("Camera frames: reference | view, inlier matches (yellow), corners (green), desired (red)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: the error fractions that mark the instants b-e (a is the start, f the end)
INSTANT_FRACTIONS = (0.5, 0.2, 0.05, 0.01)


def paper_instants(error_px: Any, fractions: tuple[float, ...] = INSTANT_FRACTIONS) -> list[int]:
    """Iterations of the instants a-f of the paper's Figs. 12-15: a the start, b-e the first iterations where the
    mean corner error falls below each fraction of its initial value (``fractions``, default 1/2, 1/5, 1/20,
    1/100), f the last iteration; strictly increasing (an instant that coincides with the previous one moves one
    iteration on)."""
    e = np.asarray(error_px, float)
    if e.size == 0:
        return []
    last = len(e) - 1
    e0 = e[np.isfinite(e)][0] if np.any(np.isfinite(e)) else np.nan
    out = [0]
    for f in fractions:
        below = np.nonzero(np.isfinite(e) & (e <= f * e0))[0]
        k = int(below[0]) if below.size else last
        out.append(min(max(k, out[-1] + 1), last))
    out.append(last)
    return sorted(set(out))


def plot_paper_figures(res: Any, path: Path, width: int = 640, height: int = 480, title: str = "") -> Path:
    """Figs. 13-15 of the paper on one figure, the instants a-f (``paper_instants``) marked on each panel: the
    four corners' trajectories in the image, the mean corner error per iteration, the camera twist per iteration
    and the joint velocities (the free camera: none)."""
    c = np.asarray(res.log.corners_px, float)
    err = np.asarray(res.log.error_px, float)
    v = np.asarray(res.log.v_cam, float).reshape(-1, 6)
    qd = np.asarray(res.log.qd, float) if res.log.qd else None
    marks = paper_instants(err)
    fig, axes = plt.subplots(2, 2, figsize=(12.0, 8.4))
    ax = axes[0, 0]
    for i in range(4):
        col = _CORNER_COLOURS[i]
        if len(c):
            ax.plot(c[:, i, 0], c[:, i, 1], "-", color=col, lw=1.2, label=f"corner {i + 1}")
        ax.plot(res.desired_px[i, 0], res.desired_px[i, 1], "x", color=col, ms=9, mew=2)
    for k, it in enumerate(marks):
        if it < len(c) and np.all(np.isfinite(c[it])):
            ax.plot(c[it, :, 0], c[it, :, 1], "k.", ms=4)
            j = int(np.argmin(c[it, :, 1]))
            ax.annotate(chr(97 + k), c[it, j], textcoords="offset points", xytext=(3, -9), fontsize=9)
    ax.set_xlim(0, width)
    ax.set_ylim(height, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title("Fig. 13: feature trajectories (x desired; a-f instants)", fontsize=10)
    ax.legend(fontsize=7, loc="best")
    ax = axes[0, 1]
    ax.semilogy(np.arange(len(err)), err, "k-")
    ax.set_xlabel("iteration")
    ax.set_ylabel("mean corner error (px)")
    ax.set_title("Fig. 15: feature error norm", fontsize=10)
    ax = axes[1, 0]
    for j, name in enumerate(["vx (m/s)", "vy", "vz", "wx (rad/s)", "wy", "wz"]):
        ax.plot(np.arange(len(v)), v[:, j], "-" if j < 3 else "--", lw=1, label=name)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("iteration")
    ax.set_ylabel("camera twist")
    ax.set_title("camera velocity (camera frame)", fontsize=10)
    ax.legend(ncol=2, fontsize=7)
    ax = axes[1, 1]
    if qd is not None and len(qd):
        for j in range(qd.shape[1]):
            ax.plot(np.arange(len(qd)), qd[:, j], lw=1, label=f"q{j + 1}")
        ax.legend(ncol=3, fontsize=7)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("iteration")
    ax.set_ylabel("joint velocity (rad/s)")
    ax.set_title("Fig. 14: joint velocities", fontsize=10)
    for ax in (axes[0, 1], axes[1, 0], axes[1, 1]):
        for k, it in enumerate(marks):
            ax.axvline(it, color="0.6", lw=0.6, ls=":")
            ax.text(it, 0.02, chr(97 + k), transform=ax.get_xaxis_transform(), fontsize=8, ha="right", va="bottom",
                    color="0.3")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_result(res: Any, out_dir: str | Path, prefix: str = "servo", width: int = 640, height: int = 480,
                ) -> list[Path]:
    """Write every figure for one run under ``out_dir``; returns the written paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        plot_feature_trajectories(res, out / f"{prefix}_fig13_features.png", width, height),
        plot_joint_velocities(res, out / f"{prefix}_fig14_joint_velocities.png"),
        plot_feature_error(res, out / f"{prefix}_fig15_feature_error.png"),
        plot_camera_velocity(res, out / f"{prefix}_camera_velocity.png"),
    ]
    strip = plot_frame_strip(res, out / f"{prefix}_fig12_frames.png")
    if strip is not None:
        paths.insert(0, strip)
    return paths

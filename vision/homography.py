"""Planar homography decomposition (Malis & Vargas 2007) and per-corner depth that stays right near the goal.

Convention: the target plane seen from the *desired* (reference) view satisfies ``n*ᵀ X* = d*`` (n* a unit
normal in the desired camera frame, pointing from the camera towards the plane, d* > 0 its distance). A point
moves to the current camera frame as ``X = R X* + t``, so normalised image points obey
``m ∝ G m*`` with the Euclidean homography ``G = R + t n*ᵀ / d*``. With G scaled so that its middle singular
value is 1 (Malis-Vargas) and its sign so that depths are positive, each plane point has
``X = Z* G m*``, hence the depth ``Z = Z* (G m*)_3``: exact for any motion, including t → 0 where the
decomposition into (R, t, n) becomes ambiguous.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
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


def decompose(G: np.ndarray, m_star: np.ndarray | None = None) -> list[HomographySolution]:
    """All (R, t/d*, n) solutions of a Euclidean homography (normalised coordinates, identity intrinsics).

    With ``m_star`` (N, 2), only the solutions that keep those reference points in front of the plane are
    kept (OpenCV's visibility filter). The plane normal ``n`` here points from the camera towards the plane.
    """
    G = _check("G", G, (3, 3))
    _, Rs, ts, ns = cv2.decomposeHomographyMat(G, np.eye(3))
    idx = list(range(len(Rs)))
    if m_star is not None:
        m = np.asarray(m_star, dtype=float).reshape(-1, 2)
        pts = np.hstack([m, np.ones((len(m), 1))])
        # OpenCV's filter works on pixel points through the same camera matrix (identity here)
        before = pts[:, :2].reshape(-1, 1, 2).astype(np.float32)
        after = pts @ G.T
        after = (after[:, :2] / after[:, 2:3]).reshape(-1, 1, 2).astype(np.float32)
        kept = cv2.filterHomographyDecompByVisibleRefpoints(Rs, ns, before, after)
        idx = [] if kept is None else [int(i) for i in np.asarray(kept).ravel()]
    sols = []
    for i in idx:
        n = np.asarray(ns[i], float).ravel()
        t = np.asarray(ts[i], float).ravel()
        sols.append(HomographySolution(np.asarray(Rs[i], float), t, n))
    return sols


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

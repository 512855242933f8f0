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

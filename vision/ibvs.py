"""Image-based visual servoing of image points, in the shape of ViSP's ``vpServo`` (eye-in-hand, camera frame).

Features are normalised image points s = (x₁, y₁, …, x_N, y_N); the error is e = s − s*; the control law is
``v = −λ L̂⁺ e`` with L̂ one of

- ``current``: L(s, Z) at the current features and (estimated) depths,
- ``desired``: L(s*, Z*) (constant),
- ``mean``: ½ (L(s, Z) + L(s*, Z*)) (Malis' choice; robust to large rotations about the optical axis),

and λ constant or adaptive, ``λ(x) = (λ₀ − λ∞) exp(−λ'₀ x / (λ₀ − λ∞)) + λ∞``, evaluated like ViSP on
x = ‖L̂⁺ e‖∞ (the velocity before the gain). v = (v_x, v_y, v_z, ω_x, ω_y, ω_z) in the camera frame, m/s and rad/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from servoplan.contract.errors import InvalidRequest

CURRENT, DESIRED, MEAN = "current", "desired", "mean"
INTERACTIONS = (CURRENT, DESIRED, MEAN)


def point_interaction_matrix(xy: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Stacked interaction matrix (2N, 6) of normalised points ``xy`` (N, 2) at depths ``Z`` (N,) metres.

    Rows per point: ẋ = [−1/Z, 0, x/Z, xy, −(1+x²), y] v and ẏ = [0, −1/Z, y/Z, 1+y², −xy, −x] v.
    """
    p = np.asarray(xy, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"xy must have shape (N, 2), got {p.shape}")
    z = np.asarray(Z, dtype=float).reshape(-1)
    if z.shape[0] != p.shape[0]:
        raise ValueError(f"Z must have shape ({p.shape[0]},), got {z.shape}")
    x, y = p[:, 0], p[:, 1]
    iz = 1.0 / z
    L = np.zeros((2 * len(p), 6))
    L[0::2] = np.stack([-iz, 0 * x, x * iz, x * y, -(1 + x * x), y], axis=1)
    L[1::2] = np.stack([0 * x, -iz, y * iz, 1 + y * y, -x * y, -x], axis=1)
    return L


@dataclass(frozen=True)
class AdaptiveGain:
    """ViSP's adaptive gain: ``gain_zero`` = λ(0), ``gain_inf`` = λ(∞), ``slope_zero`` = |λ'(0)| (all > 0, λ(0) > λ(∞)).
    """

    gain_zero: float = 4.0
    gain_inf: float = 0.4
    slope_zero: float = 30.0

    def __post_init__(self) -> None:
        vals = (self.gain_zero, self.gain_inf, self.slope_zero)
        if not all(isinstance(v, int | float) and np.isfinite(v) and v > 0 for v in vals):
            raise InvalidRequest("adaptive gain values must be positive numbers", field="gain.adaptive")
        if self.gain_zero <= self.gain_inf:
            raise InvalidRequest("λ(0) must exceed λ(∞)", field="gain.adaptive")

    def __call__(self, x: float) -> float:
        """λ at the norm ``x`` (the ∞-norm of L̂⁺ e)."""
        a = self.gain_zero - self.gain_inf
        return float(a * np.exp(-self.slope_zero / a * x) + self.gain_inf)


@dataclass(frozen=True)
class IBVSOptions:
    """Controller settings.

    Parameters
    ----------
    interaction : str
        ``current`` | ``desired`` | ``mean`` (default ``current``, ViSP's default in its tutorials).
    gain : float or AdaptiveGain
        Constant λ in (0, 100] (1/s; default 0.5) or an ``AdaptiveGain``.
    sv_threshold : float
        Singular values of L̂ below this fraction of the largest are dropped in the pseudo-inverse, in
        (0, 0.1] (default 1e-6, ViSP's ``vpMatrix::pseudoInverse`` default).
    """

    interaction: str = CURRENT
    gain: float | AdaptiveGain = 0.5
    sv_threshold: float = 1e-6

    def __post_init__(self) -> None:
        if self.interaction not in INTERACTIONS:
            raise InvalidRequest(f"must be one of {', '.join(INTERACTIONS)}", field="interaction")
        if not isinstance(self.gain, AdaptiveGain) and (
            not isinstance(self.gain, int | float) or not np.isfinite(self.gain) or not 0 < self.gain <= 100
        ):
            raise InvalidRequest("must be a number in (0, 100] or {'adaptive': [l0, linf, slope0]}", field="gain")
        if not isinstance(self.sv_threshold, int | float) or not 0 < self.sv_threshold <= 0.1:
            raise InvalidRequest("must be in (0, 0.1]", field="sv_threshold")

    def gain_at(self, x: float) -> float:
        """λ for the velocity norm ``x``."""
        return self.gain(x) if isinstance(self.gain, AdaptiveGain) else float(self.gain)


class IBVS:
    """The point-feature visual servo task (eye-in-hand, velocities in the camera frame).

    Configure once with ``IBVSOptions``; call ``set_desired(s_star, Z_star)``; then once per frame
    ``compute_control_law(s, Z)``. ``error``, ``interaction_matrix`` and ``singular_values`` read back the last step
    (copies).
    """

    def __init__(self, options: IBVSOptions | None = None) -> None:
        self.options = options or IBVSOptions()
        self._s_star: np.ndarray | None = None
        self._Z_star: np.ndarray | None = None
        self._L_star: np.ndarray | None = None
        self._e = np.zeros(0)
        self._L = np.zeros((0, 6))
        self._sv = np.zeros(0)
        self._gain = 0.0

    def set_desired(self, s_star: np.ndarray, Z_star: np.ndarray) -> None:
        """Desired normalised points ``s_star`` (N, 2) (N ≥ 3) and their depths ``Z_star`` (N,) in metres."""
        s = np.asarray(s_star, dtype=float).reshape(-1, 2).copy()
        Z = np.asarray(Z_star, dtype=float).reshape(-1).copy()
        if len(s) < 3 or Z.shape != (len(s),) or not np.all(Z > 0) or not np.all(np.isfinite(s)):
            raise ValueError(f"need N >= 3 points (N, 2) and N positive depths, got {s.shape} and {Z.shape}")
        self._s_star, self._Z_star = s, Z
        self._L_star = point_interaction_matrix(s, Z)

    @property
    def dimension(self) -> int:
        """Task dimension 2N."""
        return 0 if self._s_star is None else 2 * len(self._s_star)

    def compute_control_law(self, s: np.ndarray, Z: np.ndarray | None = None) -> np.ndarray:
        """Camera twist v (6,) for the current normalised points ``s`` (N, 2) at depths ``Z`` (N,) (metres).

        ``Z`` may be omitted only with the ``desired`` interaction matrix.
        """
        if self._s_star is None:
            raise RuntimeError("call set_desired() first")
        s = np.asarray(s, dtype=float).reshape(-1, 2)
        if s.shape != self._s_star.shape:
            raise ValueError(f"s must have shape {self._s_star.shape}, got {s.shape}")
        mode = self.options.interaction
        if mode == DESIRED:
            L = self._L_star
        else:
            if Z is None:
                raise ValueError("Z is required with the current and mean interaction matrices")
            Lc = point_interaction_matrix(s, Z)
            L = Lc if mode == CURRENT else 0.5 * (Lc + self._L_star)
        e = (s - self._s_star).reshape(-1)
        U, sv, Vt = np.linalg.svd(L, full_matrices=False)
        tol = self.options.sv_threshold * (sv[0] if sv.size else 0.0)
        inv = np.where(sv > tol, 1.0 / np.where(sv > tol, sv, 1.0), 0.0)
        Lp_e = Vt.T @ (inv * (U.T @ e))
        lam = self.options.gain_at(float(np.max(np.abs(Lp_e))))
        self._e, self._L, self._sv, self._gain = e, L, sv, lam
        return -lam * Lp_e

    @property
    def error(self) -> np.ndarray:
        """e = s − s* (2N,) of the last step."""
        return self._e.copy()

    @property
    def interaction_matrix(self) -> np.ndarray:
        """L̂ (2N, 6) of the last step."""
        return self._L.copy()

    @property
    def singular_values(self) -> np.ndarray:
        """Singular values (6,) of L̂ at the last step."""
        return self._sv.copy()

    @property
    def gain(self) -> float:
        """λ used at the last step."""
        return self._gain


def se3_exp(v: np.ndarray, dt: float) -> np.ndarray:
    """The 4x4 displacement exp([v]ˆ dt) of a constant twist v = (v, ω) (6,) held for ``dt`` seconds (frame-local)."""
    v = np.asarray(v, dtype=float).reshape(6)
    u, w = v[:3] * dt, v[3:] * dt
    th = float(np.linalg.norm(w))
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-9:
        R = np.eye(3) + W
        V = np.eye(3) + 0.5 * W
    else:
        A = np.sin(th) / th
        B = (1 - np.cos(th)) / th**2
        C = (1 - A) / th**2
        R = np.eye(3) + A * W + B * W @ W
        V = np.eye(3) + B * W + C * W @ W
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = V @ u
    return T

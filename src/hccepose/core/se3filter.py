"""A constant-velocity filter of poses on SE(3) (rotation R, translation t mm), one step per frame.

The state is the pose (R, t) and its velocity per frame (w: rotation vector, rad / frame, applied on the left,
R_next = exp(w) R; v: mm / frame). Each frame it predicts ``R_p = exp(w) R``, ``t_p = t + v`` and corrects
with the measured pose by the alpha-beta rule on the residuals ``r_R = log(R_m R_p^T)`` and
``r_t = t_m - t_p``:

    R = exp(alpha_r r_R) R_p        w = w + beta_r r_R
    t = t_p + alpha_t r_t           v = v + beta_t r_t

(the second measurement sets the velocity outright, so a constant-velocity track is followed exactly from
the second frame on). ``alpha = beta = 1`` follows the measurements; smaller values smooth them. The rotation
stays a rotation: it is only ever multiplied by exponentials of rotation vectors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: below this angle (rad) the exponential and logarithm use their series
_SMALL = 1e-8


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) of rotation vector ``w`` (3,) rad (Rodrigues)."""
    w = np.asarray(w, dtype=np.float64)
    theta = float(np.linalg.norm(w))
    A = _skew(w)
    if theta < _SMALL:
        return np.eye(3) + A + 0.5 * A @ A
    return np.eye(3) + np.sin(theta) / theta * A + (1.0 - np.cos(theta)) / theta**2 * A @ A


def so3_log(R: np.ndarray) -> np.ndarray:
    """The rotation vector (3,) rad of rotation ``R`` (3, 3), angle in [0, pi]."""
    R = np.asarray(R, dtype=np.float64)
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos))
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < _SMALL:
        return 0.5 * axis
    if np.pi - theta < 1e-6:  # near a half turn: the axis from the symmetric part
        B = (R + np.eye(3)) / 2.0
        k = int(np.argmax(np.diag(B)))
        a = B[:, k] / np.sqrt(max(B[k, k], 1e-300))
        return theta * a / np.linalg.norm(a)
    return theta / (2.0 * np.sin(theta)) * axis


def orthonormalise(R: np.ndarray) -> np.ndarray:
    """The rotation nearest to ``R`` (3, 3) (SVD), to keep rounding from drifting over long tracks."""
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])
    return U @ D @ Vt


@dataclass
class PoseFilter:
    """The alpha-beta filter of the module docstring; gains in [0, 1] (rotation ``*_r``, translation ``*_t``)."""

    alpha_r: float = 1.0
    beta_r: float = 1.0
    alpha_t: float = 1.0
    beta_t: float = 1.0
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    w: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    updates: int = 0

    def __post_init__(self) -> None:
        for name in ("alpha_r", "beta_r", "alpha_t", "beta_t"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"PoseFilter {name} must be in [0, 1], got {value}")

    def predict(self, frames: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """The pose expected ``frames`` frames after the last update (ValueError before the first)."""
        if self.R is None or self.t is None:
            raise ValueError("PoseFilter.predict before the first update")
        return so3_exp(frames * self.w) @ self.R, self.t + frames * self.v

    def update(self, R: np.ndarray, t: np.ndarray, frames: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Correct with the pose measured ``frames`` frames after the last update; returns the filtered pose."""
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64).reshape(3)
        if self.R is None or self.t is None:
            self.R, self.t = orthonormalise(R), t.copy()
        elif self.updates == 1:  # the second pose: the velocity from the first two
            self.w, self.v = so3_log(R @ self.R.T) / frames, (t - self.t) / frames
            self.R, self.t = orthonormalise(R), t.copy()
        else:
            R_p, t_p = self.predict(frames)
            r_R, r_t = so3_log(R @ R_p.T), t - t_p
            self.R = orthonormalise(so3_exp(self.alpha_r * r_R) @ R_p)
            self.t = t_p + self.alpha_t * r_t
            self.w = self.w + self.beta_r * r_R / frames
            self.v = self.v + self.beta_t * r_t / frames
        self.updates += 1
        return self.R.copy(), self.t.copy()

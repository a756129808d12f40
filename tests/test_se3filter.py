"""core.se3filter: the exponential and logarithm of SO(3), and the constant-velocity pose filter."""

from __future__ import annotations

import numpy as np
import pytest

from hccepose.core.geometry import is_rotation, rotation_about_axis
from hccepose.core.se3filter import PoseFilter, so3_exp, so3_log


@pytest.mark.parametrize("angle", [0.0, 1e-10, 0.3, 2.0, np.pi - 1e-8, np.pi])
def test_exp_log_round_trip(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    R = rotation_about_axis(axis, angle)
    assert np.allclose(so3_exp(angle * axis), R, atol=1e-12)
    w = so3_log(R)
    assert np.isclose(np.linalg.norm(w), angle, atol=1e-7)
    assert np.allclose(so3_exp(w), R, atol=1e-7)  # at pi the axis sign is free; the rotation is not


def _constant_velocity(n: int):
    w = np.array([0.02, -0.01, 0.03])  # rad / frame
    v = np.array([1.5, -0.5, 2.0])  # mm / frame
    R0, t0 = rotation_about_axis([0.0, 1.0, 0.0], 0.7), np.array([10.0, -20.0, 500.0])
    return [(so3_exp(k * w) @ R0, t0 + k * v) for k in range(n)]


def test_a_constant_velocity_track_is_reproduced_with_smoothing_gains():
    track = _constant_velocity(30)
    f = PoseFilter(alpha_r=0.3, beta_r=0.1, alpha_t=0.4, beta_t=0.2)
    for k, (R, t) in enumerate(track):
        R_f, t_f = f.update(R, t)
        assert np.allclose(R_f, R, atol=1e-9) and np.allclose(t_f, t, atol=1e-9), k
    R_p, t_p = f.predict(3)  # three frames ahead on the same track
    R_3, t_3 = so3_exp(32 * np.array([0.02, -0.01, 0.03])) @ track[0][0], track[0][1] + 32 * np.array([1.5, -0.5, 2.0])
    assert np.allclose(R_p, R_3, atol=1e-9) and np.allclose(t_p, t_3, atol=1e-9)


def test_a_frame_gap_is_bridged_by_the_velocity():
    track = _constant_velocity(10)
    f = PoseFilter(alpha_r=0.5, beta_r=0.2, alpha_t=0.5, beta_t=0.2)
    for R, t in track[:4]:
        f.update(R, t)
    R_f, t_f = f.update(*track[7], frames=4)  # frames 4..6 missed
    assert np.allclose(R_f, track[7][0], atol=1e-9) and np.allclose(t_f, track[7][1], atol=1e-9)


def test_smoothing_lowers_the_jitter_and_keeps_rotations():
    rng = np.random.default_rng(0)
    track = _constant_velocity(200)
    f = PoseFilter(alpha_r=0.3, beta_r=0.05, alpha_t=0.3, beta_t=0.05)
    raw_err, filt_err = [], []
    for R, t in track:
        R_n = so3_exp(rng.normal(0, 0.01, 3)) @ R
        t_n = t + rng.normal(0, 2.0, 3)
        R_f, t_f = f.update(R_n, t_n)
        assert is_rotation(R_f, 1e-9)
        raw_err.append(np.linalg.norm(t_n - t))
        filt_err.append(np.linalg.norm(t_f - t))
    assert np.mean(filt_err[20:]) < 0.7 * np.mean(raw_err[20:])


def test_follow_mode_is_the_measurement_and_gains_are_checked():
    f = PoseFilter()
    rng = np.random.default_rng(1)
    for _ in range(5):
        R, t = so3_exp(rng.normal(0, 1, 3)), rng.normal(0, 100, 3)
        R_f, t_f = f.update(R, t)
        assert np.allclose(R_f, R, atol=1e-9) and np.allclose(t_f, t)
    with pytest.raises(ValueError, match="alpha_t"):
        PoseFilter(alpha_t=1.5)
    with pytest.raises(ValueError, match="before the first update"):
        PoseFilter().predict()

"""Pose errors and the BOP19 protocol on hand-computed cases."""

import numpy as np
import pytest

from hccepose.bop import ContinuousSymmetry, ModelInfo
from hccepose.core.geometry import rotation_about_axis, symmetry_transforms
from hccepose.evaluate import matching, pose_errors

CUBE = np.array([[x, y, z] for x in (-50, 50) for y in (-50, 50) for z in (-50, 50)], dtype=float)
R0 = rotation_about_axis([1.0, 2.0, 3.0], 0.7)
T0 = np.array([10.0, -20.0, 600.0])
IDENTITY = [(np.eye(3), np.zeros(3))]


def test_translation_offset_gives_known_errors():
    shift = np.array([3.0, 4.0, 0.0])  # 5 mm
    assert pose_errors.add(R0, T0 + shift, R0, T0, CUBE) == pytest.approx(5.0)
    assert pose_errors.mssd(R0, T0 + shift, R0, T0, CUBE, IDENTITY) == pytest.approx(5.0)
    assert pose_errors.translation_error(T0 + shift, T0) == pytest.approx(5.0)
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    # pure x/y shift at equal depth: each projected point moves by f * |shift_xy| / z_cam
    points = np.array([[0.0, 0.0, 0.0]])
    assert pose_errors.mspd(np.eye(3), T0 + shift, np.eye(3), T0, K, points, IDENTITY) == pytest.approx(
        600.0 * 5.0 / 600.0
    )


def test_rotation_add_and_adi():
    R_e = R0 @ rotation_about_axis([0, 0, 1], np.pi / 2)  # the cube maps onto itself
    assert pose_errors.adi(R_e, T0, R0, T0, CUBE) == pytest.approx(0.0, abs=1e-9)
    # ADD: each corner moves to a neighbouring corner at distance 100 (corners in the z-planes rotate 90 deg)
    assert pose_errors.add(R_e, T0, R0, T0, CUBE) == pytest.approx(100.0)
    assert pose_errors.rotation_error_deg(R_e, R0) == pytest.approx(90.0)


def test_mssd_symmetric_object_rotated_by_its_symmetry_scores_zero():
    info = ModelInfo(
        diameter=173.2, min_xyz=np.full(3, -50.0), size_xyz=np.full(3, 100.0),
        symmetries_continuous=[ContinuousSymmetry(np.array([0.0, 0.0, 1.0]), np.zeros(3))],
    )
    syms = symmetry_transforms(info)
    angle = 2 * np.pi * 17 / len(syms)  # on the sampling grid
    R_e = R0 @ rotation_about_axis([0, 0, 1], angle)
    assert pose_errors.mssd(R_e, T0, R0, T0, CUBE, syms) == pytest.approx(0.0, abs=1e-6)
    assert pose_errors.mssd(R_e, T0, R0, T0, CUBE, IDENTITY) > 10.0


def test_vsd_identical_and_disjoint():
    depth = np.zeros((20, 20))
    depth[5:15, 5:15] = 500.0
    K = np.array([[100.0, 0, 10], [0, 100.0, 10], [0, 0, 1]])
    taus = [10.0, 50.0]
    assert np.allclose(pose_errors.vsd(depth, depth, depth, K, 15.0, taus), 0.0)
    other = np.zeros_like(depth)
    other[0:4, 0:4] = 500.0
    assert np.allclose(pose_errors.vsd(other, depth, depth, K, 15.0, taus), 1.0)
    # estimate 30 mm behind the GT everywhere: counted wrong for tau 10, right for tau 50
    behind = np.where(depth > 0, depth + 30.0, 0.0)
    err = pose_errors.vsd(behind, depth, np.zeros_like(depth), K, 15.0, taus)
    assert err[0] == pytest.approx(1.0) and err[1] == pytest.approx(0.0)


def test_greedy_match_follows_score_order():
    # est 0 (higher score) takes GT 1 (its lowest error); est 1 then only has GT 0 (error 0.9 < 1.0)
    errors = np.array([[0.5, 0.1], [0.9, 0.05]])
    assert matching.greedy_match(errors, 1.0) == 2
    assert matching.greedy_match(errors, 0.6) == 1  # est 1's GT 1 is taken; GT 0 at 0.9 is too far
    # strict threshold: est 0's 0.1 does not count, so GT 1 stays free for est 1 (0.05)
    assert matching.greedy_match(errors, 0.1) == 1
    assert matching.greedy_match(errors, 0.05) == 0


def _target(mssd, mspd, vsd, add=None, inst=1, diameter=100.0):
    shape = np.array(mssd, dtype=float).shape
    return matching.TargetErrors(
        1, 1, 1, inst, diameter, np.arange(shape[0], 0, -1, dtype=float),
        mssd=np.array(mssd, float), mspd=np.array(mspd, float), vsd=np.array(vsd, float),
        add=np.array(add if add is not None else mssd, float), adi=np.array(add if add is not None else mssd, float),
    )


def test_bop19_perfect_and_known_fractions():
    zeros_vsd = np.zeros((1, 1, 10))
    perfect = matching.bop19_scores([_target([[0.0]], [[0.0]], zeros_vsd)])
    assert perfect == pytest.approx({"AR_MSSD": 1.0, "AR_MSPD": 1.0, "AR_VSD": 1.0, "AR": 1.0})
    # MSSD 12 mm with diameter 100: correct for thresholds 15..50 mm -> 8 of 10; MSPD 22 px -> 6 of 10
    vsd = np.full((1, 1, 10), 0.27)  # correct for theta 0.3..0.5 -> 5 of 10, for every tau
    scores = matching.bop19_scores([_target([[12.0]], [[22.0]], vsd)])
    assert scores["AR_MSSD"] == pytest.approx(0.8)
    assert scores["AR_MSPD"] == pytest.approx(0.6)
    assert scores["AR_VSD"] == pytest.approx(0.5)
    assert scores["AR"] == pytest.approx((0.8 + 0.6 + 0.5) / 3)
    # a target without estimates counts as a miss: recall halves
    missing = _target(np.zeros((0, 1)), np.zeros((0, 1)), np.zeros((0, 1, 10)))
    halved = matching.bop19_scores([_target([[0.0]], [[0.0]], zeros_vsd), missing])
    assert halved["AR"] == pytest.approx(0.5)


def test_add_recall_and_auc():
    t = _target([[20.0]], [[0.0]], np.zeros((1, 1, 10)), add=[[20.0]], diameter=100.0)
    scores = matching.add_scores([t], "add")
    assert scores["auc"] == pytest.approx(0.8)  # 1 - 20 / 100
    assert scores["recall_0.1d"] == 0.0  # 20 mm > 10 mm
    t2 = _target([[5.0]], [[0.0]], np.zeros((1, 1, 10)), add=[[5.0]], diameter=100.0)
    assert matching.add_scores([t, t2], "add")["recall_0.1d"] == pytest.approx(0.5)


def _vis_target(mssd, mspd, vsd, add, visib, diameter=100.0):
    """A target whose GT columns have the given visib_fract; VSD errors the same for every tau."""
    mssd = np.array(mssd, float)
    vsd = np.repeat(np.array(vsd, float)[..., None], 10, axis=-1)
    return matching.TargetErrors(1, 1, 1, mssd.shape[1], diameter, np.arange(mssd.shape[0], 0, -1, dtype=float),
                                 mssd=mssd, mspd=np.array(mspd, float), vsd=vsd, add=np.array(add, float),
                                 adi=np.array(add, float), gt_ids=list(range(mssd.shape[1])), gt_visib=list(visib))


def test_scores_by_visibility_on_a_hand_made_case():
    from hccepose.evaluate.visibility import bin_index, scores_by_visibility

    assert [bin_index(v) for v in (0.0, 0.2499, 0.25, 0.75, 1.0, 1.01)] == [0, 0, 1, 3, 3, None]
    targets = [
        # a perfect estimate of a 90 %-visible GT
        _vis_target([[0.0]], [[0.0]], [[0.0]], [[0.0]], [0.9]),
        # a hopeless estimate of a GT visible at exactly 0.25 (bin [0.25, 0.5))
        _vis_target([[1000.0]], [[1000.0]], [[1.0]], [[1000.0]], [0.25]),
        # two GTs at 0.6 and 0.7: est 0 exact on GT 0; est 1 on GT 1 with MSSD 12 mm (8 of 10 thresholds),
        # MSPD 22 px (6 of 10), VSD 0.2 (6 of 10), ADD 9 mm (< 0.1 d)
        _vis_target([[0.0, 500.0], [500.0, 12.0]], [[0.0, 500.0], [500.0, 22.0]], [[0.0, 1.0], [1.0, 0.2]],
                    [[0.0, 500.0], [500.0, 9.0]], [0.6, 0.7]),
        # one estimate, two GTs: the overall matching gives it the 0.8-visible GT (3 mm), the 0.1 one is missed
        _vis_target([[5.0, 3.0]], [[5.0, 3.0]], [[0.5, 0.0]], [[5.0, 3.0]], [0.1, 0.8]),
    ]
    out = scores_by_visibility(targets, with_vsd=True)
    assert list(out) == ["[0, 0.25)", "[0.25, 0.5)", "[0.5, 0.75)", "[0.75, 1]"]
    assert [b["instances"] for b in out.values()] == [1, 1, 2, 2]
    low, quarter, mid, high = out.values()
    assert low["bop19"] == pytest.approx({"AR_MSSD": 0.0, "AR_MSPD": 0.0, "AR_VSD": 0.0, "AR": 0.0})
    assert quarter["bop19"]["AR"] == 0.0 and quarter["add_s"]["recall_0.1d"] == 0.0
    assert mid["bop19"]["AR_MSSD"] == pytest.approx((1.0 + 0.8) / 2)
    assert mid["bop19"]["AR_MSPD"] == pytest.approx((1.0 + 0.6) / 2)
    assert mid["bop19"]["AR_VSD"] == pytest.approx((1.0 + 0.6) / 2)
    assert mid["bop19"]["AR"] == pytest.approx((0.9 + 0.8 + 0.8) / 3)
    assert mid["add_s"]["recall_0.1d"] == 1.0
    assert high["bop19"] == pytest.approx({"AR_MSSD": 1.0, "AR_MSPD": 1.0, "AR_VSD": 1.0, "AR": 1.0})
    assert high["visib"] == [0.75, 1.0]
    # without VSD, AR is the mean of MSSD and MSPD; an empty bin has NaN scores and 0 instances
    no_vsd = scores_by_visibility(targets[2:3], with_vsd=False)
    assert "AR_VSD" not in no_vsd["[0.5, 0.75)"]["bop19"]
    assert no_vsd["[0.5, 0.75)"]["bop19"]["AR"] == pytest.approx((0.9 + 0.8) / 2)
    assert no_vsd["[0, 0.25)"]["instances"] == 0 and np.isnan(no_vsd["[0, 0.25)"]["bop19"]["AR"])


# ---- a sphere-like object: every rotation about its centre (SO(3))


def _ball(centre=(5.0, -3.0, 2.0), radius=40.0):
    import trimesh

    from hccepose.core.geometry import FullRotation

    pts = np.asarray(trimesh.creation.icosphere(3, radius=radius).vertices) + np.asarray(centre)
    return pts, FullRotation(centre=np.asarray(centre, dtype=np.float64)), np.asarray(centre, dtype=np.float64)


K_BALL = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def test_full_rotation_errors_vanish_for_any_rotation_about_the_centre():
    pts, group, c = _ball()
    R_g, t_g = rotation_about_axis((1, 2, 3), 0.4), np.array([10.0, -20.0, 600.0])
    R_e = rotation_about_axis((-2, 1, 0.5), 2.1) @ R_g
    t_e = R_g @ c + t_g - R_e @ c  # the same centre in the camera
    mssd, mspd = pose_errors.mssd_mspd(R_e, t_e, R_g, t_g, K_BALL, pts, group)
    assert mssd == pytest.approx(0.0, abs=1e-9) and mspd == pytest.approx(0.0, abs=1e-6)
    info = ModelInfo(diameter=80.0, min_xyz=np.full(3, -40.0), size_xyz=np.full(3, 80.0), symmetries_continuous=[
        ContinuousSymmetry(axis=np.array([0.0, 0.0, 1.0]), offset=c), ContinuousSymmetry(
            axis=np.array([1.0, 0.0, 0.0]), offset=c)])
    circles = pose_errors.mssd(R_e, t_e, R_g, t_g, pts, symmetry_transforms(info, 0.05))
    assert circles > 10.0  # BOP's samples of the two circles miss this rotation


def test_full_rotation_mssd_is_the_distance_of_the_posed_centres():
    pts, group, c = _ball()
    R_g, t_g = rotation_about_axis((0, 1, 0), 0.3), np.array([0.0, 0.0, 500.0])
    R_e, d = rotation_about_axis((1, 1, 0), 1.3), np.array([3.0, -4.0, 12.0])
    t_e = R_g @ c + t_g - R_e @ c + d
    mssd, _ = pose_errors.mssd_mspd(R_e, t_e, R_g, t_g, None, pts, group)
    assert mssd == pytest.approx(13.0, abs=1e-9)


def test_full_rotation_mspd_lies_between_its_analytic_bounds():
    """A sphere (radius r = 40) on the optical axis at z = 500 mm, moved d = 6 mm sideways. Every GT point under
    any symmetry lies on the GT sphere, whose image is the disc about the principal point of radius
    f r / sqrt(z^2 - r^2): no matching beats the farthest estimated vertex's distance to that disc (about f d / z
    = 7.2 px); Q = I gives f d / z_near at the nearest vertex. The minimum lies in between."""
    pts, group, c = _ball(centre=(0.0, 0.0, 0.0))
    R, t_g = np.eye(3), np.array([0.0, 0.0, 500.0])
    t_e = t_g + np.array([6.0, 0.0, 0.0])
    _, mspd = pose_errors.mssd_mspd(R, t_e, R, t_g, K_BALL, pts, group)
    uv_e = pose_errors._project_cam(K_BALL, pts + t_e)
    disc = 600.0 * 40.0 / np.sqrt(500.0**2 - 40.0**2)
    lower = float(np.maximum(np.linalg.norm(uv_e - [320.0, 240.0], axis=1) - disc, 0.0).max())
    at_identity = 600.0 * 6.0 / (pts[:, 2] + 500.0).min()
    assert 6.5 < lower <= mspd <= at_identity + 1e-9
    assert at_identity == pytest.approx(pose_errors.mssd_mspd(R, t_e, R, t_g, K_BALL, pts, [(np.eye(3),
                                                                                             np.zeros(3))])[1])


def test_the_evaluator_reads_two_continuous_axes_as_the_full_group(tmp_path):
    """A models/ folder whose sphere has continuous symmetries about z and x (as ``models --detect-symmetries``
    writes them): the evaluator's object model carries the full group, not the two circles."""
    import trimesh

    from hccepose.bop import BopDataset
    from hccepose.bop.models_dir import save_models_dir
    from hccepose.core.geometry import FullRotation
    from hccepose.evaluate.runner import load_object_models
    from hccepose.mesh import Mesh, compute_model_info

    tm = trimesh.creation.icosphere(2, radius=30.0)
    mesh = Mesh(np.asarray(tm.vertices), np.asarray(tm.faces), None, None, None, "ball")
    axes = [{"axis": [0, 0, 1], "offset": [0, 0, 0]}, {"axis": [1, 0, 0], "offset": [0, 0, 0]}]
    save_models_dir(tmp_path / "models", {1: mesh}, {1: compute_model_info(mesh, symmetries_continuous=axes)})
    model = load_object_models(BopDataset(tmp_path), [1])[1]
    assert isinstance(model.symmetries, FullRotation) and np.allclose(model.symmetries.centre, 0.0)
    R_e, t = rotation_about_axis((1, 1, 1), 2.0), np.array([0.0, 0.0, 400.0])
    assert pose_errors.mssd_mspd(R_e, t, np.eye(3), t, K_BALL, model.points, model.symmetries)[0] == \
        pytest.approx(0.0, abs=1e-9)

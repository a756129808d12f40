"""The PnP's settings (pnp.PnPSettings, a section of the inference settings): the pnp modules' own choices and
default, the generated CLI flags, and the Estimator passing them to solve_pose (the pose it returns is
solve_pose's with those settings)."""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pytest
import torch
from stand_in import K
from test_inference import _box, _exact_network

from hccepose import config
from hccepose.cli import predict as predict_cli
from hccepose.config import ConfigError
from hccepose.core.geometry import crop_pixel_grid
from hccepose.detect.boxes import BoxDetection
from hccepose.inference.config import PredictConfig
from hccepose.inference.estimator import Estimator
from hccepose.inference.settings import InferenceSettings
from hccepose.pnp import MIN_CONFIDENCE, REFINE_ERRORS, SCORINGS, STRATEGIES, PnPSettings, solve_pose
from hccepose.synth.objects import builtin_object


def test_the_settings_take_their_choices_and_default_from_the_pnp_modules():
    choices = {f.name: f.metadata["choices"] for f in dataclasses.fields(PnPSettings)}
    assert choices["strategy"] is STRATEGIES and choices["refine_error"] is REFINE_ERRORS
    assert choices["scoring"] is SCORINGS
    s = InferenceSettings().pnp
    assert (s.scoring, s.min_confidence) == ("marginal", MIN_CONFIDENCE)
    with pytest.raises(ConfigError, match="strategy"):
        PnPSettings(strategy="x")


def test_scoring_and_min_confidence_flags_are_generated_and_checked():
    parser = argparse.ArgumentParser()
    predict_cli.add_arguments(parser)
    base = ["--checkpoints", "x.pt", "--out", "o"]
    args = parser.parse_args([*base, "--scoring", "count", "--min-confidence", "0.3"])
    s = predict_cli.config_from_args(args).inference.pnp
    assert (s.scoring, s.min_confidence) == ("count", 0.3)
    assert predict_cli.config_from_args(parser.parse_args(base)) == PredictConfig(checkpoints=("x.pt",), out="o")
    with pytest.raises(SystemExit):  # argparse's choices
        parser.parse_args([*base, "--scoring", "median"])
    with pytest.raises(ConfigError, match="min_confidence"):
        predict_cli.config_from_args(parser.parse_args([*base, "--min-confidence", "1.5"]))
    assert config.to_dict(InferenceSettings(pnp=PnPSettings(scoring="count")))["pnp"]["scoring"] == "count"


@pytest.fixture(scope="module")
def exact_case():
    """The exact network of tests/test_inference.py with the codes of a quarter of the pixels replaced by random
    ones (so that the confidence is below 1)."""
    mesh, info = builtin_object("drill")
    box = _box(mesh)
    net, _ = _exact_network(mesh, info, box)
    logits = net.model.logits
    rng = np.random.default_rng(0)
    bad = torch.from_numpy(rng.random(logits.shape[2:]) < 0.25)
    codes = torch.from_numpy(rng.choice([-12.0, 12.0], logits[0, 1:].shape).astype(np.float32))
    logits[0, 1:] = torch.where(bad, codes, logits[0, 1:])
    return net, box


def _estimate(net, box, **settings):
    image = np.zeros((240, 320, 3), np.uint8)
    return Estimator([net], seed=0, **settings).estimate(image, K, [BoxDetection(1, tuple(box), 0.9)])[0]


def test_estimator_passes_scoring_to_solve_pose(exact_case):
    net, box = exact_case
    est = Estimator([net], seed=0)
    for scoring in SCORINGS:
        e = _estimate(net, box, scoring=scoring)
        grid = crop_pixel_grid(e.crop, net.output_size)
        ref = {s: solve_pose(e.crop_mask, e.front_xyz, e.back_xyz, grid, K, threshold_px=est.inlier_threshold(
            e.crop, net.output_size), rng=0, scoring=s) for s in SCORINGS}
        assert e.success
        np.testing.assert_array_equal(e.R, ref[scoring].R)  # the same solve, bit for bit
        other = next(s for s in SCORINGS if s != scoring)
        assert not np.array_equal(e.R, ref[other].R)  # and not the other scoring's


def test_estimator_min_confidence_turns_a_pose_into_a_failure(exact_case):
    net, box = exact_case
    good = _estimate(net, box)
    assert good.success and 0.5 < good.confidence < 1.0
    strict = _estimate(net, box, min_confidence=min(1.0, good.confidence + 0.01))
    assert not strict.success and strict.has_pose
    assert "below" in strict.reason
    np.testing.assert_array_equal(strict.R, good.R)  # the pose is kept, only flagged
    assert strict.score == good.score == pytest.approx(0.9 * good.confidence)  # ranked by its confidence
    assert _estimate(net, box, min_confidence=good.confidence - 0.01).success


@pytest.mark.parametrize("drop", [False, True])
def test_predict_writes_a_low_confidence_pose_unless_told_to_drop_it(exact_case, tmp_path, drop):
    """A pose below min_confidence goes into the results CSV with its score (BOP scores only gain from it) and is
    flagged in estimates.jsonl with its pose; --drop-low-confidence leaves it out of the CSV."""
    import json

    from hccepose.bop import load_results_csv, write_rgb
    from hccepose.inference.predict import predict_image

    net, box = exact_case
    good = _estimate(net, box)
    image = tmp_path / "image.png"
    write_rgb(image, np.zeros((240, 320, 3), np.uint8))
    est = Estimator([net], seed=0, min_confidence=min(1.0, good.confidence + 0.01))
    out = tmp_path / "pred"
    summary = predict_image(image, K, [BoxDetection(1, tuple(box), 0.9)],
                            PredictConfig(out=out, coords=False, drop_low_confidence=drop), est)
    rows = load_results_csv(summary.results_csv)
    (record,) = [json.loads(line) for line in (out / "estimates.jsonl").read_text().splitlines()]
    assert record["low_confidence"] and not record["success"]
    np.testing.assert_allclose(np.reshape(record["R"], (3, 3)), good.R)
    run = json.loads((out / "run.json").read_text())
    assert (run["low_confidence_estimates"], run["drop_low_confidence"]) == (1, drop)
    if drop:
        assert rows == []
    else:
        (row,) = rows
        assert row.score == pytest.approx(good.score)
        np.testing.assert_allclose(row.R, good.R, atol=1e-6)

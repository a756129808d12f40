"""hccepose ablate: the statistics on hand-made cases with known answers, the per-instance scores against the
evaluator's pooled ones, arms that differ in exactly one setting, the cache, and resume after a kill."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from tiny import tiny_dataset

from hccepose.ablate import stats
from hccepose.ablate.arms import ARMS, NETWORKS, STUDIES, parse_studies, units
from hccepose.ablate.scoring import instance_scores
from hccepose.evaluate.matching import TargetErrors, add_scores, bop19_scores

# ------------------------------------------------------------------------------------------------ statistics


def test_bootstrap_of_a_constant_is_exact_and_of_seed_effects_spans_the_seeds():
    assert stats.summarise(np.full((3, 50), 0.4))["ci95"] == pytest.approx([0.4, 0.4])
    # every instance scores its seed's value: only the seed draw matters; 3 draws from {0, .5, 1} average to 0
    # with probability 1/27 = 3.7 % > 2.5 % (and to 1 likewise), so the 95 % interval is exactly [0, 1]
    x = np.repeat(np.array([[0.0], [0.5], [1.0]]), 40, axis=1)
    s = stats.summarise(x, replicates=4000)
    assert s["ci95"] == pytest.approx([0.0, 1.0])
    assert s["mean"] == pytest.approx(0.5) and s["std_seeds"] == pytest.approx(0.5)


def test_bootstrap_over_instances_matches_the_binomial_interval():
    x = np.zeros((1, 400))
    x[0, :200] = 1.0  # p = 0.5, n = 400: normal theory 0.5 +- 1.96 * 0.025
    lo, hi = stats.summarise(x, replicates=4000)["ci95"]
    assert lo == pytest.approx(0.451, abs=0.008) and hi == pytest.approx(0.549, abs=0.008)


def test_paired_tests_known_p_values():
    a = np.repeat(np.array([[1.0], [2.0], [3.0]]), 5, axis=1)
    b = np.zeros_like(a)
    # seed differences 1, 2, 3: t = 2 / (1 / sqrt 3) = 3.464 with 2 degrees of freedom: p = 0.0742
    assert stats.paired_t_seeds(a, b) == pytest.approx(0.07418, abs=1e-4)
    # 10 instances, all differences positive and distinct: exact Wilcoxon p = 2 / 2^10
    a = np.arange(1.0, 11.0)[None, :]
    assert stats.wilcoxon_instances(a, np.zeros_like(a)) == pytest.approx(2 / 1024)
    assert stats.wilcoxon_instances(a, a) == 1.0
    c = stats.compare(np.full((2, 30), 0.7), np.full((2, 30), 0.6))
    assert c["diff"] == pytest.approx(0.1) and c["ci95"] == pytest.approx([0.1, 0.1])
    with pytest.raises(ValueError, match="same"):
        stats.compare(np.zeros((2, 3)), np.zeros((3, 3)))


def test_verdicts():
    assert stats.verdict({"ci95": [0.01, 0.05]}, 1.5) == "holds"
    assert stats.verdict({"ci95": [0.01, 0.05]}, -0.9) == "reversed"
    assert stats.verdict({"ci95": [-0.01, 0.05]}, 1.5) == "noise"
    assert stats.verdict({"ci95": [0.01, 0.05]}, None) == "no paper number"


# ------------------------------------------------------------------------------------------------ per instance


def _random_targets(rng) -> list[TargetErrors]:
    targets = []
    for k in range(40):
        n_gt = int(rng.integers(0, 3))  # 0, 1 or 2 valid GTs for inst_count 2: missing slots count as missed
        n_est = int(rng.integers(0, 3))
        shape = (n_est, n_gt)
        d = 100.0
        targets.append(TargetErrors(
            scene_id=0, im_id=k, obj_id=1, inst_count=2, diameter=d, scores=np.sort(rng.random(n_est))[::-1],
            mssd=rng.random(shape) * 0.6 * d, mspd=rng.random(shape) * 60, vsd=rng.random(shape + (10,)),
            add=rng.random(shape) * 0.2 * d, adi=rng.random(shape) * 0.2 * d, gt_ids=list(range(n_gt)),
            gt_visib=[1.0] * n_gt))
    return targets


def test_instance_scores_average_to_the_pooled_scores():
    targets = _random_targets(np.random.default_rng(3))
    inst = instance_scores(targets)
    assert len(inst["keys"]) == 80 and len(set(inst["keys"])) == 80
    assert np.mean(inst["ar"]) == pytest.approx(bop19_scores(targets)["AR"], abs=1e-12)
    assert np.mean(inst["add_s"]) == pytest.approx(add_scores(targets, "add")["recall_0.1d"], abs=1e-12)
    no_vsd = instance_scores(targets, with_vsd=False)
    assert np.mean(no_vsd["ar"]) == pytest.approx(bop19_scores(targets, with_vsd=False)["AR"], abs=1e-12)


# ------------------------------------------------------------------------------------------------ arms


def test_arms_and_units():
    assert parse_studies("all") == STUDIES and parse_studies("weighting,codec") == ("codec", "weighting")
    with pytest.raises(ValueError, match="studies"):
        parse_studies("codecs")
    work = units(STUDIES)
    assert list(work) == ["hbce-h3", "cce-h3", "hcce-h3", "hcce-h0", "hcce-h1"]
    assert work["hcce-h3"] == ["default", "f", "b", "bf", "thr0.75", "thr3"]  # bfu = thr1.5 = HCCE = h3: one run
    assert units(("weighting",)) == {"hcce-h0": ["default"], "hcce-h1": ["default"], "hcce-h3": ["default"]}
    assert len({a.id for a in ARMS}) == len(ARMS)


# ------------------------------------------------------------------------------------------------ end to end


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return tiny_dataset(tmp_path_factory.mktemp("ablate") / "ds", {"train_pbr": 2, "val": 1, "test": 1},
                        images_per_scene=2, width=96, height=72, distractors=0)


def _cfg(dataset, out, **changes):
    from hccepose.ablate.runner import AblationConfig

    base = dict(dataset=str(dataset), out=str(out), recipe="cpu", preset="small", input_size=32, levels=2,
                batch_size=2, iterations=4, seeds=2, threads="1", device="cpu", vsd=False, replicates=200)
    base.update(changes)
    return AblationConfig(**base)


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def test_the_networks_configs_differ_in_exactly_one_setting(dataset, tmp_path):
    from hccepose.ablate.runner import base_settings, train_config

    base = base_settings(_cfg(dataset, tmp_path), 4)
    configs = {net: _flat(train_config(base, net, 0, tmp_path / net, "cpu").to_dict()) for net in NETWORKS}
    ref = configs["hcce-h3"]
    for net, changed in {"cce-h3": {"network.scheme"}, "hbce-h3": {"network.scheme"}, "hcce-h0": {"loss.weighting"},
                         "hcce-h1": {"loss.weighting"}}.items():
        assert {k for k in ref if k != "run.out" and ref[k] != configs[net][k]} == changed, net


def test_strategy_variants_share_the_network_and_differ_in_one_setting(dataset, tmp_path):
    from hccepose.ablate import runner
    from hccepose.bop import load_results_csv
    from hccepose.inference.config import PredictConfig
    from hccepose.inference.estimator import Estimator
    from hccepose.inference.predict import predict_split

    out = tmp_path / "abl"
    runner.run_ablation(_cfg(dataset, out, studies="strategy", seeds=1))
    pred = out / "predictions" / "hcce-h3"
    settings = {v.name: json.loads((v / "seed0" / "predictions" / "run.json").read_text())["settings"]
                for v in pred.iterdir()}
    assert sorted(settings) == ["b", "bf", "default", "f", "thr0.75", "thr3"]
    for name, changed in {"f": {"strategy"}, "b": {"strategy"}, "bf": {"strategy"},
                          "thr0.75": {"threshold_output_px"}, "thr3": {"threshold_output_px"}}.items():
        assert {k for k in settings["default"] if settings["default"][k] != settings[name][k]} == changed
    # the estimator that kept the network outputs gave what a fresh one gives for the last variant
    ckpt = out / "networks" / "hcce-h3" / "seed0" / "last.pt"
    fresh = predict_split(PredictConfig(dataset=dataset, checkpoints=[ckpt], out=tmp_path / "fresh", gt_boxes=True,
                                        threads="1", coords=False, progress=False),
                          Estimator.from_checkpoints([ckpt], threshold_output_px=3.0))
    ours = load_results_csv(pred / "thr3" / "seed0" / "predictions" / fresh.results_csv.name)
    theirs = load_results_csv(fresh.results_csv)
    assert [(r.R.tolist(), r.t.tolist()) for r in ours] == [(r.R.tolist(), r.t.tolist()) for r in theirs]
    # the same study on a given network: the trained one gives the trained run's scores
    given = runner.run_ablation(_cfg(dataset, tmp_path / "given", studies="strategy", checkpoints=(str(ckpt),)))
    trained = json.loads((out / "ablation.json").read_text())["studies"]["strategy"]["arms"]
    for ours_arm, their_arm in zip(given["studies"]["strategy"]["arms"], trained):
        assert ours_arm["per_seed"] == their_arm["per_seed"]
    with pytest.raises(ValueError, match="only the strategy study"):
        runner.run_ablation(_cfg(dataset, tmp_path / "bad", studies="codec", checkpoints=(str(ckpt),)))


def test_a_killed_ablation_continues_where_it_stopped(dataset, tmp_path, monkeypatch):
    import hccepose.train.loop as loop
    from hccepose.ablate import runner
    from hccepose.model.checkpoint import load_checkpoint

    out = tmp_path / "abl"
    cfg = _cfg(dataset, out, studies="weighting", seeds=1)
    calls = {"train": 0}
    real_step, real_train = loop.train_step, loop.train

    def killed_after_a_checkpoint(run, *a, **k):  # noqa: ANN001
        # the third network, after its checkpoint at step 2 of 4 (counted_train sets the interval to 2)
        if calls["train"] == 3 and run.step == 2:
            raise KeyboardInterrupt("killed")
        return real_step(run, *a, **k)

    def counted_train(cfg, *a, **k):  # noqa: ANN001
        calls["train"] += 1
        return real_train(cfg.replace(checkpoint_interval=2), *a, **k)

    monkeypatch.setattr(loop, "train_step", killed_after_a_checkpoint)
    monkeypatch.setattr(loop, "train", counted_train)
    with pytest.raises(KeyboardInterrupt):
        runner.run_ablation(cfg)
    stopped = out / "networks" / "hcce-h3" / "seed0"
    assert load_checkpoint(stopped / "last.pt").step == 2
    assert (out / "predictions" / "hcce-h1" / "default" / "seed0" / "ablate_done.json").is_file()
    with pytest.raises(ValueError, match="resume"):  # never silently started over
        runner.run_ablation(cfg)
    monkeypatch.setattr(loop, "train_step", real_step)
    calls["train"] = 0
    summary = runner.run_ablation(_cfg(dataset, out, studies="weighting", seeds=1, resume=True))
    assert summary["complete"]
    assert calls["train"] == 1  # only the stopped one: the two finished networks and their predictions were reused
    unit = {u["network"]: u for u in summary["run"]["units"]}["hcce-h3"]
    assert unit["training"] == {"cached": False, "resumed": True, "steps": 4, "seconds": unit["training"]["seconds"]}
    # (that a resumed run equals an uninterrupted one bit for bit is test_train.py's test_resume_equals_uninterrupted)
    resumed = load_checkpoint(stopped / "last.pt")
    assert resumed.step == 4
    saved = {n: _flat(yaml.safe_load((out / "networks" / n / "seed0" / "config.yaml").read_text()))
             for n in ("hcce-h0", "hcce-h3")}
    assert {k for k in saved["hcce-h3"] if k != "run.out" and saved["hcce-h3"][k] != saved["hcce-h0"][k]} \
        == {"loss.weighting"}
    data = json.loads((out / "ablation.json").read_text())
    rows = {r["name"]: r for r in data["studies"]["weighting"]["arms"]}
    assert data["complete"] and data["instances"] == 2 and rows["h3"]["paper"] == 61.95
    assert {(c["a"], c["b"]) for c in data["studies"]["weighting"]["comparisons"]} == {
        ("weighting/h0", "weighting/h1"), ("weighting/h0", "weighting/h3"), ("weighting/h1", "weighting/h3")}
    assert "| h3 | 61.95 |" in (out / "ablation.md").read_text()
    assert (out / "report" / "index.html").is_file() and (out / "report" / "weighting.png").is_file()

    def nothing_to_redo(*a, **k):
        raise AssertionError("a finished network or prediction was made again")

    monkeypatch.setattr(loop, "train", nothing_to_redo)
    monkeypatch.setattr(runner, "_predict_stage", nothing_to_redo)
    again = runner.run_ablation(_cfg(dataset, out, studies="weighting", seeds=1))
    assert {r["name"]: r["per_seed"] for r in again["studies"]["weighting"]["arms"]} == \
        {n: r["per_seed"] for n, r in rows.items()}
    report = runner.run_ablation(_cfg(dataset, out, studies="weighting", seeds=1, report_only=True))
    assert report["studies"] == again["studies"]
    with pytest.raises(FileNotFoundError, match="plan.json"):
        runner.run_ablation(_cfg(dataset, tmp_path / "none", studies="weighting", report_only=True))

"""hccepose.config's mechanism on the training settings (hccepose.train.config): sections, one validator, flat
(older) files and checkpoints, recipes, generated flags."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from hccepose import config
from hccepose.cli.flags import flag_name
from hccepose.config import ConfigError, leaves
from hccepose.train.config import RECIPES, DetectorTrainConfig, TrainConfig, compose, recipe


def test_every_leaf_setting_has_a_flag_on_the_train_command():
    """A setting cannot exist without its flag: every leaf of TrainConfig (except the overrides mapping) is a
    flag of ``hccepose train``, with the field's help text and choices."""
    from hccepose.cli.train import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    flags = {opt for action in parser._actions for opt in action.option_strings}
    for path, f, _ in leaves(TrainConfig):
        if f.metadata.get("flag", True):
            assert flag_name(path) in flags, path
    assert {"--weighting", "--code-mask", "--augment-p", "--threads", "--warmup", "--recipe"} <= flags
    action = next(a for a in parser._actions if "--weighting" in a.option_strings)
    assert tuple(action.choices) == ("h0", "h1", "h3")


def test_leaf_names_are_unique_across_sections():
    names = [path.split(".")[-1] for path, _, _ in leaves(TrainConfig)]
    assert len(names) == len(set(names))


def test_flat_and_sectioned_mappings_build_the_same_config():
    flat = {"dataset": "d", "obj_id": 3, "lr": 1e-3, "weighting": "h0", "val_scenes": [1], "network": {"widths": [8]}}
    sectioned = {"data": {"dataset": "d", "obj_id": 3}, "optim": {"lr": 1e-3}, "loss": {"weighting": "h0"},
                 "validation": {"val_scenes": [1]}, "network": {"overrides": {"widths": [8]}}}
    a, b = TrainConfig.from_dict(flat), TrainConfig.from_dict(sectioned)
    assert a == b and a.optim.lr == 1e-3 and a.network.overrides == {"widths": [8]}
    assert TrainConfig.from_dict(a.to_dict()) == a


def test_an_older_flat_config_with_warmup_steps_keeps_its_warm_up_share():
    cfg = TrainConfig.from_dict({"iterations": 1000, "warmup_steps": 100, "lr_schedule": "cosine"})
    assert cfg.optim.warmup == pytest.approx(0.1)


@pytest.mark.parametrize("changes, words", [
    ({"batch_size": 0}, "batch_size: must be >= 1"),
    ({"augment_p": 1.5}, "augment_p: must be <= 1"),
    ({"lr": 0.0}, "lr: must be > 0"),
    ({"weighting": "h2"}, "weighting: must be one of"),
    ({"device": "tpu"}, "run.device: must be auto, cpu"),
    ({"threads": "0"}, "run.threads: must be"),
    ({"dzi_scale": [1.3, 0.7]}, "data.dzi_scale: must be"),
    ({"bacth_size": 3}, "unknown setting 'bacth_size'"),
    ({"lr": "fast"}, "expected a number"),
])
def test_one_validator_names_the_setting(changes, words):
    with pytest.raises(ConfigError, match=words):
        TrainConfig.from_dict(changes)


def test_cross_field_rules_name_their_field():
    with pytest.raises(ConfigError) as info:
        TrainConfig.from_dict({"threads": "many"}, source="c.yaml")
    assert (info.value.field, info.value.source) == ("run.threads", "c.yaml")


def test_replace_changes_leaves_by_name_and_validates():
    cfg = TrainConfig().replace(lr=1e-3, out="x")
    assert (cfg.optim.lr, cfg.run.out) == (1e-3, "x")
    with pytest.raises(ConfigError):
        cfg.replace(batch_size=-1)


def test_the_records_are_frozen():
    cfg = TrainConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.optim.lr = 1.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        DetectorTrainConfig(dataset="d", out="o").lr = 1.0  # type: ignore[misc]


def test_an_unknown_recipe_names_the_recipe_field():
    with pytest.raises(ConfigError) as info:
        recipe("gpu-fast")
    assert info.value.field == "recipe" and "paper" in info.value.message
    assert set(RECIPES) == {"paper", "cpu"}


def test_compose_layers_recipe_file_and_changes(tmp_path):
    (tmp_path / "c.json").write_text('{"lr": 0.5, "obj_id": 7}')
    cfg = compose("cpu", tmp_path / "c.json", {"obj_id": 2})
    assert (cfg.network.preset, cfg.optim.lr, cfg.data.obj_id) == ("lite", 0.5, 2)
    assert compose() == TrainConfig()
    with pytest.raises(ConfigError, match="c.json: .*bacth"):
        (tmp_path / "c.json").write_text('{"bacth": 1}')
        compose(None, tmp_path / "c.json")


def test_importing_the_training_settings_does_not_import_torch():
    import subprocess
    import sys

    code = ("import sys, hccepose.train.config, hccepose.cli.train, hccepose.cli.detector; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_cpu_recipe_is_the_demos_training_and_flags_override_it(tmp_path):
    from hccepose.cli.train import add_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    (tmp_path / "c.yaml").write_text("optim:\n  lr: 0.001\n  minutes: 2.0\n")  # minutes: not in the recipe
    args = parser.parse_args(["--recipe", "cpu", "--dataset", "d", "--config", str(tmp_path / "c.yaml"),
                              "--iterations", "10"])
    cfg = config_from_args(args)
    assert (cfg.network.preset, cfg.network.levels, cfg.loss.code_mask, cfg.data.augment_p) == ("lite", 4, "gt", 0.5)
    assert cfg.optim.lr == 0.001 and cfg.optim.iterations == 10  # the file over the recipe, the flag over both
    assert cfg.optim.batch_size == 32 and cfg.optim.lr_schedule == "cosine" and cfg.optim.minutes == 2.0
    assert cfg.data.workers == 1  # one loader process beside training: it holds up on a busy CPU


def test_config_files_round_trip_sectioned(tmp_path):
    cfg = TrainConfig.from_dict({"dataset": "/x", "val_scenes": [2, 3], "minutes": 1.5, "threads": "2"})
    for name in ("c.yaml", "c.toml", "c.json"):
        path = config.save_config(cfg, tmp_path / name)
        assert config.load_config(path, TrainConfig) == cfg
    assert "[optim]" in (tmp_path / "c.toml").read_text()


def test_every_synth_setting_has_a_flag():
    """hccepose synth: hand-written flags for the common settings, generated ones for every other field."""
    from hccepose.cli.synth import HAND_WRITTEN, add_arguments
    from hccepose.synth.generate import SynthConfig

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    dests = {action.dest for action in parser._actions}
    for path, f, _ in leaves(SynthConfig):
        if f.metadata.get("flag", True):
            assert path in dests, path  # a hand-written flag's dest is its field's name too
    assert set(HAND_WRITTEN) <= {p for p, _, _ in leaves(SynthConfig)}
    args = parser.parse_args(["--objects", "drill", "--out", "x", "--jpg-quality", "80", "--K", "500", "500", "80",
                              "60"])
    assert (args.jpg_quality, args.K) == (80, [500.0, 500.0, 80.0, 60.0])


def test_synth_config_ranges_come_from_its_fields():
    from hccepose.synth.generate import SynthConfig

    with pytest.raises(ValueError, match="jpg_quality: must be <= 100"):
        SynthConfig(out="x", objects=("drill",), jpg_quality=101)
    with pytest.raises(ValueError, match="width: must be <= 8192"):
        SynthConfig(out="x", objects=("drill",), width=9000)


def test_a_generated_synth_flag_reaches_the_files(tmp_path):
    import json

    from hccepose.cli import main

    assert main(["synth", "--objects", "drill", "--out", str(tmp_path / "ds"), "--split", "test", "--scenes", "1",
                 "--images-per-scene", "1", "--width", "96", "--height", "72", "--distractors", "0", "--no-progress",
                 "--depth-scale", "1.0"]) == 0
    camera = json.loads(next((tmp_path / "ds" / "test").glob("*/scene_camera.json")).read_text())
    assert {entry["depth_scale"] for entry in camera.values()} == {1.0}


def test_training_choices_are_their_owners_names():
    """The settings import their choices from torch-free modules of the owners; those are the owners' names."""
    from hccepose.core import codec
    from hccepose.detect import network as detector_network
    from hccepose.detect.names import PRESET_NAMES as DETECTOR_PRESETS
    from hccepose.model import loss, names, network, shared
    from hccepose.train.config import DataSettings, LossSettings, NetworkSettings, OptimSettings
    from hccepose.train.schedule import LR_SCHEDULES

    assert tuple(names.PRESET_NAMES) == tuple(network.PRESETS)
    assert tuple(DETECTOR_PRESETS) == tuple(detector_network.PRESETS)
    assert (shared.CONDITIONINGS, shared.DEFAULT_CONDITIONING) == (names.CONDITIONINGS, names.DEFAULT_CONDITIONING)
    choices = {f.name: f.metadata["choices"] for cls in (DataSettings, NetworkSettings, LossSettings, OptimSettings)
               for f in dataclasses.fields(cls) if f.metadata.get("choices")}
    assert choices == {"preset": names.PRESET_NAMES, "scheme": codec.SCHEMES, "weighting": loss.WEIGHTINGS,
                       "code_mask": loss.CODE_MASKS, "lr_schedule": LR_SCHEDULES}

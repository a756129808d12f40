"""The training loop: learning on a tiny object, resume == uninterrupted (bit for bit on CPU), NaN guard,
checkpoints carrying what inference needs, validation metrics, DDP with two gloo processes, the CLI."""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import socket

import numpy as np
import pytest
import torch
from stand_in import FixedLogits
from tiny import TINY_OBJ_ID, tiny_dataset

from hccepose.bop import BopDataset
from hccepose.model import build_network, load_checkpoint, load_network
from hccepose.train import build_datasets, evaluate_crops, load_object, network_config, train
from hccepose.train.config import TrainConfig


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tiny_dataset(tmp_path_factory.mktemp("tiny_train") / "ds", {"train_pbr": 3}, images_per_scene=3)


def _cfg(root, out, **changes) -> TrainConfig:
    base = dict(dataset=str(root), obj_id=TINY_OBJ_ID, preset="small", input_size=32, batch_size=2, iterations=4,
                workers=0, out=str(out), log_interval=1, progress=False, tensorboard=False, seed=1,
                checkpoint_interval=100)
    base.update(changes)
    return TrainConfig.from_dict(base)


def _params(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.state_dict().items()}


def _assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


@pytest.mark.slow
def test_training_lowers_loss_and_raises_bit_accuracy(root, tmp_path):
    cfg = _cfg(root, tmp_path / "run", batch_size=4, iterations=60, lr=1e-3, augment=False,
               dzi=False, log_interval=10, tensorboard=True)
    ds = BopDataset(root)
    mesh, info = load_object(ds, TINY_OBJ_ID)
    train_ds, _ = build_datasets(cfg, network_config(cfg), mesh, info, ds)
    torch.manual_seed(cfg.run.seed)  # the initial weights train() starts from
    before = evaluate_crops(build_network(network_config(cfg)), train_ds, None, torch.device("cpu"), pnp=False)
    result = train(cfg)
    assert result.status == "completed" and result.steps == 60
    first, last = result.history[0]["loss"], result.history[-1]["loss"]
    model, _ = load_network(result.last_checkpoint)
    after = evaluate_crops(model, train_ds, None, torch.device("cpu"), pnp=False)
    assert last < 0.8 * first  # measured: 2.79 -> 1.94
    assert after["bit_acc"] > before["bit_acc"] + 0.05  # measured: 0.513 -> 0.610
    assert after["mask_iou"] > before["mask_iou"] + 0.1  # measured: 0.25 -> 0.51
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines if x["kind"] == "train"] == [10, 20, 30, 40, 50, 60]
    assert list((tmp_path / "run" / "tb").glob("events.out.tfevents.*"))


def test_resume_equals_uninterrupted(root, tmp_path):
    """4 steps straight == 2 steps, a new train() with resume, 2 more (DZI + augmentation on)."""
    straight = train(_cfg(root, tmp_path / "a"))
    half = train(_cfg(root, tmp_path / "b", iterations=2))
    assert half.steps == 2 and (tmp_path / "b" / "last.pt").is_file()
    resumed = train(_cfg(root, tmp_path / "b"), resume=True)
    assert resumed.steps == 4
    a, b = load_checkpoint(straight.last_checkpoint), load_checkpoint(resumed.last_checkpoint)
    _assert_same(a.weights, b.weights)
    _assert_same(a.resume.loss, b.resume.loss)  # the histogram window
    for sa, sb in zip(a.resume.optimizer["state"].values(), b.resume.optimizer["state"].values()):
        _assert_same(sa, sb)
    assert [h["loss"] for h in straight.history[2:]] == [h["loss"] for h in resumed.history]
    assert not list((tmp_path / "b").glob("*.tmp"))  # atomic writes leave no temporary file


def test_resume_from_a_broken_last_checkpoint_names_it(root, tmp_path):
    """--resume with a truncated last.pt (a killed copy, a full disk): ValueError naming the file, and the CLI's
    one-line error with exit code 2."""
    from hccepose.cli import main

    half = train(_cfg(root, tmp_path / "r", iterations=1))
    data = half.last_checkpoint.read_bytes()
    half.last_checkpoint.write_bytes(data[: len(data) // 3])
    with pytest.raises(ValueError, match=str(half.last_checkpoint)):
        train(_cfg(root, tmp_path / "r", iterations=2), resume=True)
    other = train(_cfg(root, tmp_path / "o", iterations=1, obj_id=TINY_OBJ_ID, levels=4))
    with pytest.raises(ValueError, match="cannot resume"):  # another network's checkpoint
        train(_cfg(root, tmp_path / "o", iterations=2), resume=True)
    assert other.steps == 1
    assert main(["train", "--dataset", str(root), "--obj-id", "1", "--preset", "small", "--input-size", "32",
                 "--iterations", "2", "--batch-size", "2", "--workers", "0", "--out", str(tmp_path / "r"),
                 "--no-progress", "--resume"]) == 2


def test_channels_last_changes_the_layout_not_the_numbers(root, tmp_path):
    """NHWC activations (the default) and NCHW train the same steps to float32 rounding (same seed, so the same
    samples; float32, as bfloat16 rounds the two layouts' sums differently)."""
    nhwc = train(_cfg(root, tmp_path / "nhwc", iterations=3, amp=False))
    nchw = train(_cfg(root, tmp_path / "nchw", iterations=3, amp=False, channels_last=False))
    losses = [[h["loss"] for h in run.history] for run in (nhwc, nchw)]
    assert losses[0][0] == pytest.approx(losses[1][0], rel=1e-5)  # the first step: the same forward pass
    # later steps to 1e-3: Adam turns rounding-level gradients of either sign into steps of lr (a layout bug
    # changes the loss in the first digits); the weights are not compared for the same reason
    assert losses[0][1:] == pytest.approx(losses[1][1:], rel=1e-3)
    conv = "trunk.conv1.weight"
    a = load_checkpoint(nhwc.last_checkpoint).weights[conv]
    b = load_checkpoint(nchw.last_checkpoint).weights[conv]
    assert a.is_contiguous(memory_format=torch.channels_last) and not a.is_contiguous()
    assert b.is_contiguous()


def test_checkpoint_carries_inference_meta_and_validation(root, tmp_path):
    cfg = _cfg(root, tmp_path / "v", iterations=2, val_scenes=[2], val_interval=1, scenes=[0, 1])
    result = train(cfg)
    assert len(result.val_history) == 2 and result.best_checkpoint is not None
    val = result.val_history[-1]
    for k in ("mask_iou", "bit_acc", "coord_front_2", "coord_front_5", "coord_back_10", "add_s", "loss"):
        assert k in val and np.isfinite(val[k]), k
    assert 0 <= val["mask_iou"] <= 1 and 0 <= val["add_s"] <= 1 and val["instances"] == 3
    assert val["coord_front_2"] <= val["coord_front_5"] <= val["coord_front_10"]
    model, ckpt = load_network(result.last_checkpoint, device="cpu")
    ds = BopDataset(root)
    _, info = load_object(ds, TINY_OBJ_ID)
    assert ckpt.obj_id == TINY_OBJ_ID and ckpt.scheme == "hcce" and ckpt.levels == 8
    assert ckpt.input_size == 32 and ckpt.output_size == 16 and ckpt.crop_scale == 1.5
    assert ckpt.info == info  # the models_info entry, exactly
    assert ckpt.val == {k: v for k, v in result.val_history[-1].items() if k not in ("kind", "step")}
    assert TrainConfig.from_dict(ckpt.config) == cfg
    out = model(torch.zeros(1, 3, 32, 32))
    assert out.shape == (1, 49, 16, 16) and not model.training
    with pytest.raises(ValueError, match="training split"):
        train(_cfg(root, tmp_path / "w", val_split="train_pbr"))


def test_nan_loss_skips_step_then_stops(root, tmp_path):
    with pytest.warns(RuntimeWarning, match="non-finite loss"):
        ok = train(_cfg(root, tmp_path / "n1", iterations=4, max_bad_steps=3), inject_nan_at=[1, 2])
    assert ok.status == "completed" and ok.skipped_steps == 2 and ok.steps == 4
    one = train(_cfg(root, tmp_path / "n2", iterations=1))
    with pytest.warns(RuntimeWarning):
        bad = train(_cfg(root, tmp_path / "n3", iterations=10, max_bad_steps=3), inject_nan_at=range(1, 10))
    assert bad.status == "diverged" and bad.steps == 4 and bad.skipped_steps == 3
    # skipped steps change nothing: the weights are those after the one good step
    _assert_same(load_checkpoint(one.last_checkpoint).weights, load_checkpoint(bad.last_checkpoint).weights)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, cfg: TrainConfig, out: str) -> None:
    import os

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    result = train(cfg)
    total = sum(float(p.detach().double().sum()) for p in result.model.parameters())
    with open(f"{out}/rank{rank}.json", "w") as f:
        json.dump({"steps": result.steps, "status": result.status, "checksum": total}, f)


def test_ddp_two_gloo_processes(root, tmp_path):
    cfg = _cfg(root, tmp_path / "ddp", iterations=3, sync_bn=True)
    ctx = mp.get_context("fork")
    port = _free_port()
    procs = [ctx.Process(target=_ddp_worker, args=(r, 2, port, cfg, str(tmp_path))) for r in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=120)
    assert all(p.exitcode == 0 for p in procs), [p.exitcode for p in procs]
    reports = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in range(2)]
    assert all(r["steps"] == 3 and r["status"] == "completed" for r in reports)
    ckpt = load_checkpoint(tmp_path / "ddp" / "last.pt")
    assert ckpt.resume.world_size == 2 and len(ckpt.resume.rng) == 2 and ckpt.step == 3
    # DDP kept the ranks' weights identical, and rank 0 saved them
    assert reports[0]["checksum"] == reports[1]["checksum"]
    model, _ = load_network(tmp_path / "ddp" / "last.pt")
    saved = sum(float(p.detach().double().sum()) for p in model.parameters())
    assert saved == pytest.approx(reports[0]["checksum"], rel=1e-12)


def test_resume_with_other_training_settings_is_refused(root, tmp_path, caplog):
    """--resume with another lr or loss weighting: ValueError naming both settings, and last.pt untouched; more
    steps, another thread count or validation interval are fine (the step count is logged)."""
    half = train(_cfg(root, tmp_path / "r", iterations=1))
    before = half.last_checkpoint.read_bytes()
    with pytest.raises(ValueError, match=r"loss\.weighting: 'h3' in the checkpoint, 'h0' now.*optim\.lr") as err:
        train(_cfg(root, tmp_path / "r", iterations=2, lr=0.5, weighting="h0"), resume=True)
    assert "optim.lr" in str(err.value) and str(half.last_checkpoint) in str(err.value)
    assert half.last_checkpoint.read_bytes() == before
    with caplog.at_level(logging.WARNING, logger="hccepose.train.run"):
        resumed = train(_cfg(root, tmp_path / "r", iterations=2, threads="1", val_interval=7), resume=True)
    assert resumed.steps == 2
    assert any("2 steps now (1 before)" in r.getMessage() for r in caplog.records)


def test_cli_train_and_resume(root, tmp_path):
    from hccepose.cli import main

    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("preset: small\ninput_size: 32\nbatch_size: 2\nworkers: 0\ntensorboard: false\n")
    args = ["train", "--dataset", str(root), "--obj-id", "1", "--config", str(cfg_file), "--iterations", "2",
            "--out", str(tmp_path / "cli"), "--no-progress", "--seed", "3"]
    assert main(args) == 0
    assert main([*args[:8], "3", *args[9:], "--resume"]) == 0
    assert load_checkpoint(tmp_path / "cli" / "last.pt").step == 3
    assert main(["train", "--dataset", str(root), "--obj-id", "1", "--config", str(tmp_path / "nope.yaml")]) == 2


def test_cli_lite_preset_with_the_cpu_schedule(root, tmp_path):
    from hccepose.cli import main
    from hccepose.config import load_config

    out = tmp_path / "lite"
    assert main(["train", "--dataset", str(root), "--obj-id", "1", "--preset", "lite", "--input-size", "32",
                 "--iterations", "3", "--batch-size", "2", "--workers", "0", "--lr-schedule", "cosine",
                 "--warmup", "0.5", "--cache-images", "--no-channels-last", "--out", str(out),
                 "--no-progress", "--threads", "1"]) == 0
    cfg = load_config(out / "config.yaml", TrainConfig)
    assert (cfg.network.preset, cfg.optim.lr_schedule, cfg.optim.warmup, cfg.data.cache_images) == \
        ("lite", "cosine", 0.5, True)
    assert cfg.network.channels_last is False and cfg.run.threads == "1"
    end = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()][-1]
    assert end["kind"] == "end" and end["status"] == "completed" and end["step"] == 3
    assert end["threads"]["threads"] == 1 and not end["threads"]["adaptive"]
    ckpt = load_checkpoint(out / "last.pt")
    assert ckpt.network.backbone == "lite" and ckpt.input_size == 32 and ckpt.step == 3


def test_time_budget_progress_total():
    from hccepose.train.schedule import projected_total

    cfg = TrainConfig.from_dict({"minutes": 2.0, "iterations": 10_000}).optim
    # 100 steps in the first 60 s of a 120 s budget: 100 more at this pace
    assert projected_total(100, 100, 60.0, cfg) == 200
    assert projected_total(100, 100, 60.0, TrainConfig.from_dict({"minutes": 2.0, "iterations": 150}).optim) == 150
    assert projected_total(0, 0, 0.0, cfg) == 10_000


def test_lr_schedule_warms_up_then_follows_the_cosine_to_its_floor():
    from hccepose.train.schedule import lr_factor

    cfg = TrainConfig.from_dict({"lr_schedule": "cosine", "warmup": 0.1, "lr_final_factor": 0.1,
                                 "iterations": 100}).optim
    assert lr_factor(cfg, 0, 0.0) == pytest.approx(0.1)  # warm-up over 10 % of 100 steps: (step + 1) / 10
    assert lr_factor(cfg, 9, 0.09) == pytest.approx(0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi * 0.09)))
    assert lr_factor(cfg, 50, 0.5) == pytest.approx(0.55)  # half way: the mean of 1 and the floor
    assert lr_factor(cfg, 99, 1.0) == pytest.approx(0.1) and lr_factor(cfg, 99, 1.7) == pytest.approx(0.1)
    assert lr_factor(TrainConfig().optim, 5, 0.5) == 1.0  # the paper's default: constant
    with pytest.raises(ValueError, match="lr_schedule"):
        TrainConfig.from_dict({"lr_schedule": "step"})


def test_time_budget_warms_up_on_the_same_clock_as_the_decay():
    """A time-budgeted run warms up over its warm-up share of the budget, however few steps a slow machine
    makes in it: the issue's 100 warm-up steps took 88 % of a slow run's budget and the rate peaked at a quarter
    of lr. Here 20 steps fill 10 % of the budget, the same as a fast machine's 2,000."""
    from hccepose.train.schedule import lr_factor

    optim = TrainConfig.from_dict({"lr_schedule": "cosine", "warmup": 0.02, "lr_final_factor": 0.0,
                                   "iterations": 1_000_000, "minutes": 10.0}).optim
    slow = [lr_factor(optim, step, progress=step / 200) for step in range(200)]  # 200 steps fill the budget
    fast = [lr_factor(optim, step, progress=step / 20_000) for step in range(20_000)]
    assert max(slow) == pytest.approx(max(fast), abs=0.01) and max(slow) > 0.99
    assert np.argmax(slow) / 200 == pytest.approx(np.argmax(fast) / 20_000, abs=0.01)  # the peak at 2 % of the run
    assert slow[-1] == pytest.approx(0.0, abs=1e-3)


def test_cosine_run_logs_the_decaying_rate(root, tmp_path):
    result = train(_cfg(root, tmp_path / "c", iterations=6, lr=1e-3, lr_schedule="cosine", lr_final_factor=0.0))
    lrs = [h["lr"] for h in result.history]
    assert lrs == sorted(lrs, reverse=True) and lrs[0] == pytest.approx(1e-3) and len(lrs) == 6
    assert lrs[-1] == pytest.approx(1e-3 * 0.5 * (1 + np.cos(np.pi * 5 / 6)))  # the rate of step 5 (0-based)


def test_decode_levels_stop_where_the_codes_turn_to_noise(root):
    """A stand-in network with the sample's exact codes at levels 1-3 and noise at 4-8: decode 3 levels."""
    from hccepose.train.validation import select_decode_levels

    cfg = _cfg(root, "unused", augment=False, dzi=False)
    ds = BopDataset(root)
    mesh, info = load_object(ds, TINY_OBJ_ID)
    train_ds, _ = build_datasets(cfg, network_config(cfg), mesh, info, ds)
    train_ds.instances = train_ds.instances[:1]
    sample = train_ds[0]
    codes = torch.stack([sample["front_codes"], sample["back_codes"]]).view(2, 3, 8, 16, 16).clone()
    codes[:, :, 3:] = torch.rand(codes[:, :, 3:].shape, generator=torch.Generator().manual_seed(0))
    p = codes.view(48, 16, 16).clamp(1e-6, 1 - 1e-6)
    logits = torch.cat([(sample["label_mask"] * 24 - 12)[None], torch.log(p / (1 - p))])[None]
    levels, accuracy = select_decode_levels(FixedLogits(logits), train_ds, torch.device("cpu"))
    assert levels == 3 and len(accuracy) == 8
    assert accuracy[0] == accuracy[1] == accuracy[2] == 1.0  # exact up to level 3 (sub-bin decoding)
    assert max(accuracy[3:]) < 0.9


def test_final_checkpoint_names_its_decode_levels(root, tmp_path):
    result = train(_cfg(root, tmp_path / "d", iterations=2))
    ckpt = load_checkpoint(result.last_checkpoint)
    assert ckpt.decode_levels in range(1, 9)
    rec = [json.loads(line) for line in (tmp_path / "d" / "metrics.jsonl").read_text().splitlines()]
    chosen = [r for r in rec if r["kind"] == "decode_levels"]
    assert len(chosen) == 1 and chosen[0]["decode_levels"] == ckpt.decode_levels
    assert len(chosen[0]["coord_5_by_levels"]) == 8

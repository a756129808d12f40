"""One network for several objects: the shared network's conditioning (per-object heads equal a one-object
network with that head; FiLM's scale and shift), the per-object loss histograms, the balanced crop stream, the
shared checkpoint, training (resume == uninterrupted), the estimator's one forward pass for all objects, and
the CLI (train --shared, predict --checkpoints RUN)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from tiny import coloured_box

from hccepose.bop.models_dir import save_models_dir
from hccepose.model import HierarchicalLoss
from hccepose.model.checkpoint import (
    Checkpoint,
    SharedCheckpoint,
    build_shared_model,
    load_any_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from hccepose.model.network import PRESETS, CodeNetwork
from hccepose.model.shared import CONDITIONINGS, ObjectView, SharedCodeNetwork, SharedLoss
from hccepose.train.config import TrainConfig

CFG = dataclasses.replace(PRESETS["lite"], input_size=32, output_size=16, levels=2, widths=(8, 8, 8, 8),
                          aspp_channels=8, decoder_channels=8)


def _x(b: int, seed: int = 0) -> torch.Tensor:
    return torch.randn(b, 3, 32, 32, generator=torch.Generator().manual_seed(seed))


@torch.no_grad()
def test_each_head_is_a_one_object_network_with_that_head():
    torch.manual_seed(0)
    shared = SharedCodeNetwork(CFG, 3, "heads").eval()
    x, index = _x(4), torch.tensor([2, 0, 2, 1])
    out = shared(x, index)
    assert out.shape == (4, CFG.out_channels, 16, 16)
    for k in range(3):
        single = CodeNetwork(CFG).eval()
        state = {n: v for n, v in shared.state_dict().items() if not n.startswith("head_")}
        state |= {"head.weight": shared.head_weight[k][:, :, None, None], "head.bias": shared.head_bias[k]}
        single.load_state_dict(state)
        rows = index == k
        torch.testing.assert_close(out[rows], single(x[rows]), atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(ObjectView(shared, k)(x[rows]), out[rows], atol=1e-5, rtol=1e-5)
    assert not torch.allclose(out[0], shared(x[:1], torch.tensor([0]))[0])  # another head, another output


@torch.no_grad()
def test_film_starts_as_the_plain_network_and_scales_and_shifts_the_decoder():
    torch.manual_seed(0)
    shared = SharedCodeNetwork(CFG, 2, "film").eval()
    plain = CodeNetwork(CFG).eval()
    plain.load_state_dict({n: v for n, v in shared.state_dict().items() if not n.startswith("film")})
    x = _x(3)
    torch.testing.assert_close(shared(x, torch.tensor([0, 1, 1])), plain(x))  # identity at initialisation
    # object 1: the last stage's scale 0 and shift 2 -> constant features 2 -> the head's 1x1 of a constant map
    a, d = CFG.aspp_channels, CFG.decoder_channels
    shared.film.weight[1, 2 * (a + d):2 * (a + d) + d] = -1.0
    shared.film.weight[1, 2 * (a + d) + d:] = 2.0
    out = shared(x, torch.tensor([1, 0, 1]))
    expected = plain.head.bias + 2.0 * plain.head.weight[:, :, 0, 0].sum(dim=1)
    torch.testing.assert_close(out[0], expected[:, None, None].expand(-1, 16, 16))
    torch.testing.assert_close(out[1], plain(x[1:2])[0])


def test_object_index_is_checked():
    shared = SharedCodeNetwork(CFG, 2)
    with pytest.raises(ValueError, match="obj_index must lie in 0 .. 1"):
        shared(_x(1), torch.tensor([2]))
    with pytest.raises(ValueError, match="int64 tensor of shape \\[2\\]"):
        shared(_x(2), torch.tensor([0]))
    with pytest.raises(ValueError, match="conditioning must be one of"):
        SharedCodeNetwork(CFG, 2, "concat")


def test_shared_loss_is_the_share_weighted_per_object_loss_with_its_own_histograms():
    torch.manual_seed(1)
    c = CFG.code_channels
    out, mask = torch.randn(4, 1 + 2 * c, 8, 8), (torch.rand(4, 8, 8) > 0.3).float()
    front, back = torch.rand(4, c, 8, 8), torch.rand(4, c, 8, 8)
    index = torch.tensor([0, 0, 1, 0])
    shared = SharedLoss(3, "hcce", CFG.levels).train()
    loss, stats = shared(out, mask, front, back, index)
    ref = [HierarchicalLoss("hcce", CFG.levels).train() for _ in range(2)]
    l0, _ = ref[0](out[index == 0], mask[index == 0], front[index == 0], back[index == 0])
    l1, _ = ref[1](out[index == 1], mask[index == 1], front[index == 1], back[index == 1])
    torch.testing.assert_close(loss, 0.75 * l0 + 0.25 * l1)
    assert stats["loss"] == pytest.approx(float(loss)) and set(stats) >= {"loss/0", "loss/1"}
    assert [int(m.history_count) for m in shared.losses] == [1, 1, 0]  # object 2 had no crop: its window is empty
    torch.testing.assert_close(shared.losses[0].history[0], ref[0].history[0])
    assert not torch.equal(shared.losses[0].history[0], shared.losses[1].history[0])
    one, _ = SharedLoss(3, "hcce", CFG.levels).train()(out[:2], mask[:2], front[:2], back[:2], index[:2])
    l0_only, _ = HierarchicalLoss("hcce", CFG.levels).train()(out[:2], mask[:2], front[:2], back[:2])
    torch.testing.assert_close(one, l0_only)  # a batch of one object: exactly its loss


class _Fake(torch.utils.data.Dataset):
    """Stands in for a CropDataset: sample (epoch, index) -> that pair."""

    def __init__(self, n: int) -> None:
        self.n, self.skipped = n, 0

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, key):
        return {"key": key}


def test_multi_object_stream_visits_objects_equally_and_never_repeats_a_draw():
    from hccepose.data import MultiObjectCropDataset, StepSampler

    ds = MultiObjectCropDataset([_Fake(3), _Fake(1)])
    assert len(ds) == 6
    keys = list(StepSampler(len(ds), 2, seed=0, total_steps=6))  # two epochs of the stream
    samples = [ds[k] for k in keys]
    objects = [int(s["object_index"]) for s in samples]
    assert objects[:6].count(0) == objects[:6].count(1) == 3
    draws = [(o, s["key"]) for o, s in zip(objects, samples)]
    assert len(set(draws)) == len(draws)  # object 1's one instance: a new inner epoch every time
    assert sorted(s["key"] for o, s in zip(objects[:6], samples[:6]) if o == 1) == [(0, 0), (1, 0), (2, 0)]
    with pytest.raises(IndexError):
        ds[6]


def _shared_ckpt(tmp_path, conditioning="heads"):
    from hccepose.core.model_info import ModelInfo

    torch.manual_seed(0)
    net = SharedCodeNetwork(CFG, 2, conditioning)
    infos = {5: ModelInfo.from_dict({"diameter": 80.0, "min_x": -30, "min_y": -20, "min_z": -15, "size_x": 60,
                                     "size_y": 40, "size_z": 30}),
             2: ModelInfo.from_dict({"diameter": 60.0, "min_x": -25, "min_y": -18, "min_z": -12, "size_x": 50,
                                     "size_y": 36, "size_z": 24})}
    ckpt = SharedCheckpoint(network=CFG, obj_ids=[5, 2], infos=infos, weights=net.state_dict(),
                            conditioning=conditioning, decode_levels={5: 1, 2: None}, step=7)
    return save_checkpoint(ckpt, tmp_path / "shared.pt"), net


def test_shared_checkpoint_round_trip_and_one_object_readers_refuse_it(tmp_path):
    path, net = _shared_ckpt(tmp_path, "film")
    ckpt = load_any_checkpoint(path)
    assert isinstance(ckpt, SharedCheckpoint)
    assert (ckpt.obj_ids, ckpt.conditioning, ckpt.decode_levels, ckpt.step) == ([5, 2], "film", {5: 1, 2: None}, 7)
    assert ckpt.infos[2].diameter == 60.0 and ckpt.infos[5].size_xyz.tolist() == [60, 40, 30]
    x = _x(2)
    torch.testing.assert_close(build_shared_model(ckpt)(x, torch.tensor([1, 0])), net.eval()(x, torch.tensor([1, 0])))
    with pytest.raises(ValueError, match=r"a shared network of objects \[5, 2\]"):
        load_checkpoint(path)
    one = Checkpoint(network=CFG, obj_id=3, info=ckpt.infos[5], weights=CodeNetwork(CFG).state_dict())
    assert isinstance(load_any_checkpoint(save_checkpoint(one, tmp_path / "one.pt")), Checkpoint)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """Two boxes of different sizes (ids 1 and 2) in 3 scenes x 3 images (scene 2 held out for validation)."""
    from hccepose.synth.generate import SynthConfig, generate_split

    root = tmp_path_factory.mktemp("shared") / "ds"
    save_models_dir(root / "models", {1: coloured_box(), 2: coloured_box((50.0, 36.0, 24.0))})
    generate_split(SynthConfig(out=root, split="train_pbr", scenes=3, images_per_scene=3, seed=1,
                               models_dir=root / "models", width=160, height=120, targets_per_scene=(2, 2),
                               distractors=0, progress=False, overwrite=True))
    return root


def _cfg(root, out, **changes) -> TrainConfig:
    base = dict(dataset=str(root), preset="lite", input_size=32, levels=2, batch_size=4, iterations=4, workers=0,
                log_interval=1, progress=False, tensorboard=False, seed=1, checkpoint_interval=2, threads="1",
                device="cpu", val_scenes=[2], val_interval=2, val_max_instances=4, out=str(out),
                overrides={"widths": (8, 8, 8, 8), "aspp_channels": 8, "decoder_channels": 8})
    base.update(changes)
    return TrainConfig.from_dict(base)


def test_shared_training_resumes_bit_for_bit_and_validates_every_object(root, tmp_path):
    from hccepose.train.shared import train_shared

    whole = train_shared(_cfg(root, tmp_path / "whole"), [1, 2])
    assert (whole.steps, whole.status) == (4, "completed") and whole.best_checkpoint is not None
    val = whole.val_history[-1]
    assert {"obj_1/score", "obj_2/score", "obj_1/coord_5", "obj_2/add_s"} <= set(val)
    assert val["coord_5"] == pytest.approx((val["obj_1/coord_5"] + val["obj_2/coord_5"]) / 2)
    train_shared(_cfg(root, tmp_path / "split", iterations=2), [1, 2])
    resumed = train_shared(_cfg(root, tmp_path / "split"), [1, 2], resume=True)
    assert resumed.steps == 4
    a, b = load_any_checkpoint(whole.last_checkpoint), load_any_checkpoint(resumed.last_checkpoint)
    assert isinstance(a, SharedCheckpoint) and a.obj_ids == [1, 2] and set(a.decode_levels) == {1, 2}
    assert all(torch.equal(a.weights[k], b.weights[k]) for k in a.weights)
    assert all(torch.equal(a.resume.loss[k], b.resume.loss[k]) for k in a.resume.loss)
    with pytest.raises(ValueError, match=r"written for objects \[1, 2\]"):
        train_shared(_cfg(root, tmp_path / "split", iterations=6), [1], resume=True)


def test_estimator_runs_every_object_of_a_shared_checkpoint_in_one_forward_pass(tmp_path):
    from hccepose.detect.boxes import BoxDetection
    from hccepose.inference.estimator import Estimator, ObjectNetwork

    path, _ = _shared_ckpt(tmp_path)
    est = Estimator.from_checkpoints([path])
    assert est.obj_ids == [2, 5] and est.networks[5].model is est.networks[2].model
    model = est.networks[5].model
    calls = []
    model.register_forward_hook(lambda m, args, out: calls.append(args[1].tolist()))
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    boxes = [BoxDetection(5, (20, 20, 40, 30), 1.0), BoxDetection(2, (80, 50, 30, 30), 0.9),
             BoxDetection(5, (60, 10, 30, 40), 0.8)]
    shared = est.estimate(image, K, boxes)
    assert calls == [[0, 1, 0]]  # one pass, each crop with its object's index (5 -> 0, 2 -> 1)
    ckpt = load_any_checkpoint(path)
    alone = Estimator([ObjectNetwork(obj_id=o, model=ObjectView(model, k), info=ckpt.infos[o], scheme=ckpt.scheme,
                                     levels=ckpt.levels, input_size=32, output_size=16,
                                     decode_levels=ckpt.decode_levels[o]) for k, o in enumerate(ckpt.obj_ids)])
    per_object = alone.estimate(image, K, boxes)
    assert [e.obj_id for e in shared] == [5, 2, 5]
    for s, p in zip(shared, per_object):
        np.testing.assert_allclose(s.front_xyz, p.front_xyz, atol=1e-3)  # decoded with the object's own box
        assert np.array_equal(s.crop_mask, p.crop_mask) or np.mean(s.crop_mask != p.crop_mask) < 0.01


def test_cli_train_shared_then_predict_the_run(root, tmp_path):
    from hccepose.cli import main
    from hccepose.cli.train import CONDITIONINGS as CLI_CONDITIONINGS
    from hccepose.cli.train import DEFAULT_CONDITIONING as CLI_DEFAULT
    from hccepose.model.shared import DEFAULT_CONDITIONING

    assert (CLI_CONDITIONINGS, CLI_DEFAULT) == (CONDITIONINGS, DEFAULT_CONDITIONING)  # imported from model.names
    out = tmp_path / "run"
    args = ["train", "--dataset", str(root), "--obj-ids", "all", "--shared", "--preset", "lite", "--input-size",
            "32", "--levels", "2", "--batch-size", "2", "--iterations", "2", "--workers", "0", "--no-progress",
            "--no-tensorboard", "--threads", "1", "--device", "cpu", "--out", str(out)]
    assert main(args) == 0
    ckpt = load_any_checkpoint(out / "last.pt")
    assert (ckpt.obj_ids, ckpt.conditioning) == ([1, 2], DEFAULT_CONDITIONING)
    assert main(["train", "--dataset", str(root), "--shared", "--out", str(tmp_path / "y")]) == 2  # no --obj-ids
    bad = list(args)
    bad[bad.index("all")] = "1"
    assert main(bad + ["--resume"]) == 2  # other objects than the run's
    pred = tmp_path / "pred"
    assert main(["predict", "--dataset", str(root), "--split", "train_pbr", "--checkpoints", str(out),
                 "--gt-boxes", "--out", str(pred), "--max-images", "2"]) == 0
    assert json.loads((pred / "run.json").read_text())["obj_ids"] == [1, 2]

"""hccepose report: an HTML page from predict/eval outputs (fixture files in the documented formats,
scored by the real evaluation)."""

import json
import math
import re
import shutil

import cv2
import numpy as np
import pytest
import trimesh

from hccepose import cli
from hccepose.bop import (
    CameraInfo,
    GTInfo,
    GTInstance,
    PoseResult,
    results_filename,
    save_results_csv,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
    write_rgb,
)
from hccepose.bop.models_dir import load_models_dir, save_models_dir
from hccepose.core import codec
from hccepose.core.geometry import rotation_about_axis, square_crop
from hccepose.evaluate.api import evaluate_results, write_scores
from hccepose.mesh import Mesh
from hccepose.render import render_labels, render_scene
from hccepose.report import page as report
from hccepose.report import viz

W, H = 128, 96
K = np.array([[140.0, 0.0, 64.0], [0.0, 140.0, 48.0], [0.0, 0.0, 1.0]])
CROP = 32
# image -> [(obj_id, GT t)], objects apart so none occludes another
SCENE = {0: [(1, (-25.0, 0.0, 320.0)), (2, (30.0, 5.0, 330.0))], 1: [(1, (0.0, 0.0, 300.0))],
         2: [(2, (5.0, -5.0, 310.0))], 3: [(1, (10.0, 8.0, 340.0))]}
# estimate offsets (mm) per instance, in SCENE order: the smallest error is image 1, the largest image 3
OFFSETS = [4.0, 8.0, 0.5, 2.0, 14.0]


def _box(extents):
    tm = trimesh.creation.box(extents=extents)
    return Mesh(tm.vertices, tm.faces)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    root, pred = tmp / "ds", tmp / "pred"
    meshes = {1: _box((40.0, 30.0, 20.0)), 2: _box((24.0, 24.0, 36.0))}
    save_models_dir(root / "models", meshes)
    _, infos = load_models_dir(root / "models")
    scene_dir = root / "test" / "000000"
    cams, gts, gt_infos, results, records = {}, {}, {}, [], []
    k = 0
    for im_id, insts in SCENE.items():
        poses = [(rotation_about_axis([1.0, 0.5, 0.2], 0.4 + 0.3 * i), np.array(t)) for i, (_, t) in
                 enumerate(insts)]
        rendered = render_scene([meshes[o] for o, _ in insts], poses, K, W, H)
        rgb = np.full((H, W, 3), 90, np.uint8)
        for m, colour in zip(rendered.masks_visib, ((200, 180, 40), (60, 120, 220))):
            rgb[m] = colour
        write_rgb(scene_dir / "rgb" / f"{im_id:06d}.png", rgb)
        cams[im_id] = CameraInfo(K)
        gts[im_id] = [GTInstance(o, R, t) for (o, _), (R, t) in zip(insts, poses)]
        gt_infos[im_id] = []
        for (obj_id, _), (R, t), mask in zip(insts, poses, rendered.masks):
            ys, xs = np.nonzero(mask)
            bbox = (int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min()))
            n = int(mask.sum())
            gt_infos[im_id].append(GTInfo(bbox, bbox, n, n, n, 1.0))
            t_est = t + np.array([OFFSETS[k], 0.0, 0.0])
            score = 0.9 - 0.1 * k
            crop = square_crop(bbox)
            labels = render_labels(meshes[obj_id], infos[obj_id], K, R, t_est, crop, CROP)
            codes = codec.encode(np.clip(codec.normalise(labels.front_xyz.astype(float), infos[obj_id]), 0, 1))
            codes_b = codec.encode(np.clip(codec.normalise(labels.back_xyz.astype(float), infos[obj_id]), 0, 1))
            coords_file = f"coords/{im_id:06d}_{obj_id:06d}.npz"
            (pred / "coords").mkdir(parents=True, exist_ok=True)
            np.savez_compressed(pred / coords_file, ids=np.array([0, im_id, obj_id]), mask=labels.mask,
                                front_xyz=labels.front_xyz, back_xyz=labels.back_xyz,
                                crop=np.array([crop.cx, crop.cy, crop.side]), K=K,
                                codes=np.moveaxis(np.concatenate([codes, codes_b], -1), -1, 0).astype(np.float16))
            results.append(PoseResult(0, im_id, obj_id, score, R, t_est, 0.05))
            records.append({"scene_id": 0, "im_id": im_id, "obj_id": obj_id, "score": score, "success": True,
                            "reason": "", "R": R.reshape(-1).tolist(), "t": t_est.tolist(), "bbox": list(bbox),
                            "det_score": 1.0, "source": "gt-oracle", "inliers": 300, "confidence": 0.9,
                            "timings_ms": {"crop": 0.5}, "coords_file": coords_file})
            k += 1
    records.append({"scene_id": 0, "im_id": 1, "obj_id": 2, "score": 0.0, "success": False, "reason": "few points",
                    "R": None, "t": None, "bbox": [1, 1, 5, 5], "det_score": 0.2, "source": "gt-oracle",
                    "inliers": 0, "confidence": 0.0, "timings_ms": {}, "coords_file": None})
    save_scene_camera(scene_dir / "scene_camera.json", cams)
    save_scene_gt(scene_dir / "scene_gt.json", gts)
    save_scene_gt_info(scene_dir / "scene_gt_info.json", gt_infos)
    csv = pred / results_filename("hccepose", "ds", "test")
    save_results_csv(csv, results)
    (pred / "estimates.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    (pred / "run.json").write_text(json.dumps({
        "method": "hccepose", "dataset": str(root), "split": "test", "checkpoints": ["runs/a <b>"],
        "detections": "gt-oracle", "device": "cpu", "scheme": {"1": "hcce", "2": "hcce"}, "levels": {"1": 8, "2": 8},
        "results_csv": csv.name, "complete": True}))
    (pred / "timings.json").write_text(json.dumps({
        "crop": {"median_ms": 0.4, "mean_ms": 0.5}, "network": {"median_ms": 12.25, "mean_ms": 13.0},
        "decode": {"median_ms": 1.0, "mean_ms": 1.1}, "pnp": {"median_ms": 7.5, "mean_ms": 8.0},
        "image": {"median_ms": 30.0, "mean_ms": 31.0}, "n_images": 4, "n_estimates": 6}))
    scores = evaluate_results(root, "test", csv, coords_dir=pred / "coords", with_vsd=False, progress=False)
    write_scores(pred / "scores.json", scores)
    return pred


def _img_sources(page: str) -> list[str]:
    return re.findall(r'<img src="([^"]+)"', page)


def test_report_on_predict_and_eval_outputs(run_dir, tmp_path):
    scores = json.loads((run_dir / "scores.json").read_text())
    index = report.write_report(run_dir, out_dir=tmp_path / "rep", samples=4)
    assert index == tmp_path / "rep" / "index.html"
    page = index.read_text()
    ar = scores["bop19"]["AR"]
    assert 0.0 < ar < 1.0
    assert f"BOP19 AR = {ar:.3f}" in page
    assert f"{scores['per_object']['2']['bop19']['AR_MSSD']:.3f}" in page
    assert f"{scores['coords']['front_10']:.3f}" in page
    assert "GT-oracle boxes" in page
    assert "runs/a &lt;b&gt;" in page and "runs/a <b>" not in page  # escaped
    assert "12.25" in page  # timings table
    sources = _img_sources(page)
    assert "curves.png" in sources
    assert all((index.parent / s).is_file() for s in sources)
    # 2 best + 2 worst; each with a full overlay, a zoom and a code-map figure (the strip linked)
    assert page.count('<div class="sample">') == 4
    assert len([s for s in sources if s.startswith("samples/")]) == 12
    assert len(re.findall(r'<a href="samples/\w+_strip.png">', page)) == 4
    assert page.count("GT codes rendered from the mesh at the GT pose") == 4
    # the best estimate is image 1 (0.5 mm off), the worst image 3 (14 mm off)
    best = page.index("best #1")
    assert "image 1, object 1" in page[best:best + 200]
    worst = page.index("worst #1")
    assert "image 3, object 1" in page[worst:worst + 200]
    zoom = cv2.imread(str(index.parent / "samples" / "worst_00_zoom.png"))[..., ::-1]
    assert np.all(zoom == report.EST_COLOUR, axis=-1).sum() > 20
    assert np.all(zoom == report.GT_COLOUR, axis=-1).sum() > 20
    strip = cv2.imread(str(index.parent / "samples" / "best_00_strip.png"))
    assert strip.shape[:2] == viz.strip_layout(CROP, CROP)["size"]
    # the code-map figure: 4 rows (front/back x predicted/GT) of 2 + 8 tiles, each >= 96 px
    figure = cv2.imread(str(index.parent / "samples" / "best_00_codes.png"))
    assert figure.shape[0] >= 4 * 96 and figure.shape[1] >= 10 * 96
    # scores by visibility: every GT is fully visible here, so all 5 instances sit in [0.75, 1]
    bins = scores["by_visibility"]
    assert bins["[0.75, 1]"]["instances"] == 5 and bins["[0, 0.25)"]["instances"] == 0
    vis = page[page.index("Scores by visibility"):]
    assert f"<td class=key>[0.75, 1]</td><td>5</td><td>{bins['[0.75, 1]']['bop19']['AR']:.3f}</td>" in vis
    # run.json's checkpoint has no run directory here: the training section says so
    assert "checkpoint runs/a &lt;b&gt;: no metrics.jsonl" in page


def test_report_cli_with_scores_beside_folder(run_dir, tmp_path, capsys):
    parent_scores = run_dir.parent / "scores.json"
    parent_scores.write_text((run_dir / "scores.json").read_text())
    (run_dir.parent / "scores_estimates.jsonl").write_text((run_dir / "scores_estimates.jsonl").read_text())
    assert report.resolve_scores_path(run_dir, None) == run_dir / "scores.json"
    out = tmp_path / "cli"
    rc = cli.main(["report", str(run_dir), "--scores", str(parent_scores), "--out", str(out), "--samples", "1"])
    assert rc == 0
    assert str(out / "index.html") in capsys.readouterr().out
    page = (out / "index.html").read_text()
    assert page.count('<div class="sample">') == 1 and "best #1" in page


def test_scores_found_in_parent_folder(tmp_path):
    pred = tmp_path / "run" / "pred"
    pred.mkdir(parents=True)
    (tmp_path / "run" / "scores.json").write_text(json.dumps({"bop19": {"AR": 0.5}}))
    assert report.resolve_scores_path(pred, None) == tmp_path / "run" / "scores.json"


def test_missing_scores_is_a_clear_error(tmp_path, capsys):
    pred = tmp_path / "pred"
    pred.mkdir()
    with pytest.raises(FileNotFoundError, match="scores"):
        report.write_report(pred)
    with pytest.raises(FileNotFoundError, match="prediction folder not found"):
        report.write_report(tmp_path / "absent")
    with pytest.raises(FileNotFoundError, match="scores file not found"):
        report.write_report(pred, scores_path=tmp_path / "s.json")
    (pred / "scores.json").write_text("{not json")
    with pytest.raises(ValueError, match="scores.json"):
        report.write_report(pred)
    assert cli.main(["report", str(tmp_path / "absent")]) == 2
    assert "prediction folder not found" in capsys.readouterr().err


def test_report_with_scores_only(tmp_path):
    """No run.json, timings, estimates, curves, coords or segm: every such section becomes a note."""
    pred = tmp_path / "pred"
    pred.mkdir()
    scores = {"bop19": {"AR": 0.25, "AR_MSSD": 0.3, "AR_MSPD": 0.2}, "add_s": {"recall_0.1d": None, "auc": 0.1},
              "per_object": {"7": {"bop19": {"AR": 0.25}}}, "meta": {"results": "<script>x</script>"}}
    (pred / "scores.json").write_text(json.dumps(scores))
    (pred / "scores_estimates.jsonl").write_text(json.dumps(
        {"scene_id": 1, "im_id": 2, "obj_id": 7, "rank": 0, "score": 0.5, "gt_id": 0, "mssd_mm": 3.0,
         "mspd_px": 1.0, "add_s_mm": 2.0, "adi_mm": 2.0, "diameter": 100.0, "vsd_mean": None}) + "\n")
    page = report.write_report(pred).read_text()
    assert (pred / "report" / "index.html").is_file()
    assert "BOP19 AR = 0.250" in page and "obj 7" in page
    assert "&lt;script&gt;" in page and "<script>" not in page
    for note in ("no run.json", "no timings.json", "no recall curves", "no estimates.jsonl",
                 "VSD was not computed", "no coordinate accuracy", "no segmentation AP"):
        assert note in page, note
    assert _img_sources(page) == []
    assert "MSSD / diameter 0.030" in page


def test_sample_selection_and_join():
    errors = [{"scene_id": 0, "im_id": i, "obj_id": 1, "rank": 0, "score": 0.5, "mssd_mm": m, "diameter": 10.0}
              for i, m in enumerate([3.0, 1.0, None, 2.0, 5.0])]
    picked = report.select_samples(errors, 3)
    assert [(kind, r["im_id"]) for kind, r in picked] == [("best", 1), ("best", 3), ("worst", 2)]
    assert len(report.select_samples(errors, 20)) == 5
    assert report.relative_error(errors[2]) == math.inf
    estimates = [{"scene_id": 0, "im_id": 0, "obj_id": 1, "score": s, "R": [1] * 9, "t": [0, 0, 1], "success": ok}
                 for s, ok in ((0.2, True), (0.9, True), (0.95, False), (0.5, True))]
    groups = report.group_estimates(estimates)
    assert [e["score"] for e in groups[(0, 0, 1)]] == [0.9, 0.5, 0.2]  # failures dropped, best first
    record = {"scene_id": 0, "im_id": 0, "obj_id": 1, "rank": 1, "score": 0.5}
    assert report.join_estimate(record, groups)["score"] == 0.5
    assert report.join_estimate({**record, "rank": 0, "score": 0.2}, groups)["score"] == 0.2  # closest score
    assert report.join_estimate({**record, "obj_id": 3}, groups) is None


def test_report_survives_broken_optional_inputs(run_dir, tmp_path):
    pred = tmp_path / "pred"
    shutil.copytree(run_dir, pred, ignore=shutil.ignore_patterns("report"))
    (pred / "coords" / "000001_000001.npz").write_bytes(b"not a zip")  # the best estimate's maps
    with open(pred / "estimates.jsonl", "a") as f:
        f.write(json.dumps({"score": None}) + "\n")
    page = report.write_report(pred, dataset=tmp_path / "no_dataset", samples=2).read_text()
    assert "no_dataset not found" in page
    assert "coordinate maps coords/000001_000001.npz unreadable" in page
    sources = _img_sources(page)
    assert not any(s.endswith(("_full.png", "_zoom.png")) for s in sources)
    assert "samples/worst_00_codes.png" in sources and 'href="samples/worst_00_strip.png"' in page
    assert all((pred / "report" / s).is_file() for s in sources)


def _metrics_lines(steps: int, end: dict | None) -> str:
    records = [{"kind": "train", "step": s, "lr": 1e-3 * s / steps, "loss": 3.0 - s / steps, "mask_loss": 0.5,
                "code_loss": 0.9, "samples_per_s": 8.0 + s % 3, "elapsed_s": 7.0 * s, "threads": 2 if s < 40 else 1}
               for s in range(10, steps + 1, 10)]
    records += [{"kind": "val", "step": s, "loss": 2.5, "add_s": 0.1 * i, "coord_5": 0.2, "mask_iou": 0.5,
                 "bit_acc": 0.6, "instances": 4.0, "score": 0.1 * i} for i, s in enumerate((steps // 2, steps))]
    records.append({"kind": "decode_levels", "step": steps, "decode_levels": 6, "coord_5_by_levels": [0.1] * 8})
    if end is not None:
        records.append({"kind": "end", **end})
    return "".join(json.dumps(r) + "\n" for r in records) + '{"kind": "train", "step": 9\n'  # a torn last line


def _pred_with_runs(run_dir, tmp_path, checkpoints):
    pred = tmp_path / "pred"
    shutil.copytree(run_dir, pred, ignore=shutil.ignore_patterns("report"))
    meta = json.loads((pred / "run.json").read_text())
    (pred / "run.json").write_text(json.dumps({**meta, "checkpoints": checkpoints}))
    return pred


def test_training_section_from_metrics(run_dir, tmp_path):
    """A 110-step run that hit its time budget (an end record with threads) is flagged undertrained with its
    steps/s; an older 600-step run (no end record, found through its .pt file) is not."""
    short, older = tmp_path / "short_run", tmp_path / "older_run"
    short.mkdir()
    older.mkdir()
    threads = {"threads": 1, "switches": [{"step": 40, "from": 2, "to": 1}], "steps_per_s": {"1": 0.2, "2": 0.05}}
    (short / "metrics.jsonl").write_text(_metrics_lines(110, {"status": "time_budget", "step": 113,
                                                              "seconds": 780.0, "threads": threads}))
    (older / "metrics.jsonl").write_text(_metrics_lines(600, None))
    (older / "best.pt").write_bytes(b"")
    pred = _pred_with_runs(run_dir, tmp_path, [str(short), str(older / "best.pt"), str(older / "last.pt")])
    page = report.write_report(pred, out_dir=tmp_path / "rep", samples=0).read_text()
    training = page[page.index("<h2>Training</h2>"):page.index("<h2>Scores</h2>")]
    assert training.count("<h3>") == 2  # the older run's two checkpoints are one run
    assert training.count("Undertrained network") == 1 and page.count("Undertrained network") == 2  # + the top
    assert "made only 113 steps (0.14 steps/s over 13.0 min, stopped: time_budget)" in training
    assert "<td class=key>stopped because</td><td class=key>time_budget</td>" in training
    assert "<td class=key>wall time</td><td class=key>13.0 min (780 s)</td>" in training
    assert "<td class=key>decode levels chosen</td><td class=key>6</td>" in training
    assert "<td class=key>learning rate (peak / last)</td><td class=key>0.001000 / 0.001000</td>" in training
    assert "&quot;from&quot;: 2" in training and "steps_per_s" in training  # the thread record
    older_block = training[training.index("<h3>older_run</h3>"):]
    assert "unknown (older run)" in older_block and "<td class=key>steps</td><td class=key>600</td>" in older_block
    assert "<td class=key>wall time</td><td class=key>70.0 min (4200 s)</td>" in older_block  # last elapsed_s
    assert "no thread record" in older_block and "Undertrained" not in older_block
    assert "1 line(s) of metrics.jsonl were not JSON objects" in older_block
    for name in ("training_00.png", "training_01.png"):
        picture = cv2.imread(str(tmp_path / "rep" / name))
        assert picture is not None and picture.shape[0] >= 500 and picture.shape[1] >= 800
        assert f'<img src="{name}"' in training


def test_code_figure_gt_codes_match_the_crop(run_dir):
    """GT codes rendered at the pose the saved maps were rendered at equal the saved codes (same crop, K and
    size); at the true GT pose the finest level of the worst estimate (14 mm off) differs more than the coarsest."""
    from hccepose.core.geometry import CropBox
    from hccepose.report import codemaps
    from hccepose.report.samples import Models

    scores = [json.loads(line) for line in (run_dir / "scores_estimates.jsonl").read_text().splitlines()]
    worst = next(r for r in scores if r["im_id"] == 3)
    est = next(json.loads(line) for line in (run_dir / "estimates.jsonl").read_text().splitlines()
               if json.loads(line)["im_id"] == 3)
    saved = codemaps.read_maps(run_dir, est["coords_file"])
    assert isinstance(saved.crop, CropBox) and saved.K.shape == (3, 3)
    models = Models(json.loads((run_dir / "run.json").read_text())["dataset"], "test")
    mesh, info = models.mesh(1), models.info(1)
    pred = saved.surfaces
    pred.codes, caption = codemaps.predicted_codes(pred, info, "hcce", 8)
    assert caption == "codes as predicted (sigmoid)"
    R = np.asarray(est["R"]).reshape(3, 3)
    same = codemaps.gt_surfaces(mesh, info, saved.K, saved.crop, (R, np.asarray(est["t"])), CROP, "hcce", 8)
    assert np.array_equal(same.mask, pred.mask)
    assert np.nanmax(codemaps.level_differences(pred, same, "hcce", 8)) < 2e-3  # float16 rounding only
    gt = codemaps.gt_surfaces(mesh, info, saved.K, saved.crop, models.gt_pose(worst), CROP, "hcce", 8)
    diffs = codemaps.level_differences(pred, gt, "hcce", 8)
    assert diffs.shape == (2, 8) and diffs[0, 7] > diffs[0, 0] + 0.05


def test_score_section_shows_the_detector_and_the_comparison_blocks_labelled():
    from hccepose.report.scores import section_scores

    def block(ar: float) -> dict:
        return {"bop19": {"AR": ar}, "add_s": {"recall_0.1d": ar / 2}, "targets": 7}

    scores = {**block(0.512), "detector": {"AP": 0.61, "AP50": 0.93, "AP75": 0.7, "n_gt": 7, "n_images": 2,
                                           "n_detections": 9, "per_object": {"1": {"AP": 0.61}}},
              "oracle_gt_boxes": block(0.634), "rgbd": block(0.878)}
    html = section_scores(scores)
    assert "BOP19 AR with the detector&#x27;s boxes = 0.512" in html
    assert "the oracle, for comparison): BOP19 AR = 0.634" in html
    assert "(RGB-D), from the same boxes: BOP19 AR = 0.878" in html
    order = [html.index(h) for h in ("Poses from the detector", "<h3>Poses from GT boxes", "<h3>Poses with depth")]
    assert order == sorted(order)
    assert "0.930" in html and "0.317" in html  # the detector's AP50, the oracle's ADD(-S) (0.634 / 2)
    plain = section_scores(block(0.4))  # a plain eval scores file: one table, no comparison headings
    assert "<h3>" not in plain and "BOP19 AR = 0.400" in plain

"""Parity with the BOP toolkit on a fixed tiny dataset (tests/data/parity: 2 images of 96 x 72, 10 instances of
2 box objects, one of them 2 % visible) and fixed results: box AP, mask AP, BOP19 AR and BOP24 mAP against stored
numbers, so that a drift in any of them fails.

How the stored numbers were made (once, at the commit that added this file; NOT by the toolkit's own scripts,
which need GitHub access this project does not have):
- ``REF_2D`` (box AP modal, mask AP): by :func:`_toolkit_2d` below, an independent path that does what the
  toolkit's ``scripts/calc_gt_coco.py`` (bbox_type modal) and ``scripts/eval_bop22_coco.py`` do, step by step,
  with pycocotools' COCOeval directly and none of hccepose's evaluate/ code: per target image, one annotation per
  instance with a visible pixel, box of mask_visib as ``bbox_from_binary_mask`` builds it (w = x_max - x_min + 1),
  segmentation its RLE, area its pixel count, iscrowd 0, ignore visib_fract < 0.1; COCOeval with the ``_prepare``
  of the toolkit's pycocotools fork (MartinSmeyer/cocoapi, its default COCOAPI_ISCROWD_AS_IGNORE=0: the
  annotation's ignore flag kept, iscrowd not turned into ignore); AP = stats[0], AP50 = stats[1].
- ``REF_6D`` (BOP19 AR and its parts, BOP24 mAP): hccepose's evaluator at that commit (``evaluate_results``);
  the outside check of issue 33 found it equal to the toolkit's eval_bop19_pose.py / eval_bop24_pose.py (AR
  within 0.0008, BOP24 mAP exactly) on the demo. They guard against drift; they are not the toolkit's output.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from hccepose.bop import BopDataset, Detection, PoseResult, mask_to_rle, save_detections, save_results_csv

DATA = Path(__file__).parent / "data" / "parity"

REF_2D = {"bbox_AP": 0.6676803394625177, "bbox_AP50": 0.7256011315417256, "segm_AP": 0.649009900990099,
          "segm_AP50": 0.7623762376237624}
REF_6D = {"AR": 0.5955555555555555, "AR_VSD": 0.5533333333333333, "AR_MSSD": 0.6333333333333333, "AR_MSPD": 0.6,
          "bop24_mAP": 0.7294306930693069}


def _results_and_detections(root: Path) -> tuple[list[PoseResult], list[Detection]]:
    """Fixed estimates: per GT instance, a pose moved by a known offset (or none), a mask shifted by some pixels
    (or none), one on the 2 %-visible instance, and a false positive of each kind."""
    scene = BopDataset(root).split("test").scene(0)
    poses, dets = [], []
    z_mm = [0.0, 4.0, 9.0, None, 25.0, 2.0, None, 6.0, 14.0, 1.0]  # per instance, images 0 then 1
    shift_px = [0, 1, 2, None, 3, 0, 1, None, 4, 0]
    k = 0
    for im_id in scene.image_ids:
        for gt_id, gt in enumerate(scene.gt(im_id)):
            score = 0.95 - 0.07 * k
            if z_mm[k] is not None:
                poses.append(PoseResult(0, im_id, gt.obj_id, score, gt.R, gt.t + np.array([0.0, 0.0, z_mm[k]]), 0.1))
            if shift_px[k] is not None:
                mask = np.roll(scene.read_mask_visib(im_id, gt_id), shift_px[k], axis=1)
                ys, xs = np.nonzero(mask)
                if xs.size:
                    box = (float(xs.min()), float(ys.min()), float(xs.max() - xs.min() + 1),
                           float(ys.max() - ys.min() + 1))
                    dets.append(Detection(0, im_id, gt.obj_id, score, box, mask_to_rle(mask), 0.1))
            k += 1
        gt0 = scene.gt(im_id)[0]
        poses.append(PoseResult(0, im_id, gt0.obj_id, 0.5, gt0.R, gt0.t + np.array([40.0, 0.0, 0.0]), 0.1))
        fp = np.zeros((72, 96), bool)
        fp[2:10, 80:94] = True
        dets.append(Detection(0, im_id, 1, 0.6, (80.0, 2.0, 14.0, 8.0), mask_to_rle(fp), 0.1))
    return poses, dets


def _toolkit_2d(root: Path, dets: list[Detection], ann_type: str) -> tuple[float, float]:
    """AP and AP50 as calc_gt_coco.py (modal) + eval_bop22_coco.py compute them (see the module docstring)."""
    from pycocotools import mask as mask_utils
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    ds_root = Path(root)
    gt_dir = ds_root / "test" / "000000"
    scene_gt = json.loads((gt_dir / "scene_gt.json").read_text())
    scene_gt_info = json.loads((gt_dir / "scene_gt_info.json").read_text())
    targets = json.loads((ds_root / "test_targets_bop19.json").read_text())
    target_ims = sorted({t["im_id"] for t in targets})
    images, anns = [], []
    import cv2

    for im_id in target_ims:
        images.append({"id": im_id, "width": 96, "height": 72})
        for idx, inst in enumerate(scene_gt[str(im_id)]):
            m = cv2.imread(str(gt_dir / "mask_visib" / f"{im_id:06d}_{idx:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
            if m.sum() < 1:
                continue
            rows, cols = np.any(m, axis=1), np.any(m, axis=0)
            rmin, rmax = np.where(rows)[0][[0, -1]]
            cmin, cmax = np.where(cols)[0][[0, -1]]
            rle = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
            rle["counts"] = rle["counts"].decode("ascii")
            anns.append({"id": len(anns) + 1, "image_id": im_id, "category_id": inst["obj_id"], "iscrowd": 0,
                         "area": int(m.sum()), "bbox": [int(cmin), int(rmin), int(cmax - cmin + 1),
                                                         int(rmax - rmin + 1)], "segmentation": rle,
                         "ignore": bool(scene_gt_info[str(im_id)][idx]["visib_fract"] < 0.1)})
    results = [{"image_id": d.image_id, "category_id": d.category_id, "score": d.score, "bbox": list(d.bbox),
                "segmentation": d.segmentation} for d in dets if d.image_id in target_ims]

    class ForkCOCOeval(COCOeval):
        def _prepare(self):  # the fork's, with COCOAPI_ISCROWD_AS_IGNORE=0
            p = self.params
            gts = self.cocoGt.loadAnns(self.cocoGt.getAnnIds(imgIds=p.imgIds, catIds=p.catIds))
            dts = self.cocoDt.loadAnns(self.cocoDt.getAnnIds(imgIds=p.imgIds, catIds=p.catIds))
            if p.iouType == "segm":
                for a in gts:
                    a["segmentation"] = self.cocoGt.annToRLE(a)
                for a in dts:
                    a["segmentation"] = self.cocoDt.annToRLE(a)
            for g in gts:
                g["ignore"] = g["ignore"] if "ignore" in g else 0
                g["iscrowd"] = "iscrowd" in g and g["iscrowd"]
            from collections import defaultdict

            self._gts, self._dts = defaultdict(list), defaultdict(list)
            for g in gts:
                self._gts[g["image_id"], g["category_id"]].append(g)
            for d in dts:
                self._dts[d["image_id"], d["category_id"]].append(d)
            self.evalImgs, self.eval = defaultdict(list), {}

    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = {"images": images, "annotations": anns,
                           "categories": [{"id": 1}, {"id": 2}]}
        coco_gt.createIndex()
        ev = ForkCOCOeval(coco_gt, coco_gt.loadRes(results), ann_type)
        ev.params.imgIds = sorted(coco_gt.getImgIds())
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return float(ev.stats[0]), float(ev.stats[1])


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    from hccepose.evaluate.api import evaluate_results

    tmp = tmp_path_factory.mktemp("parity")
    root = tmp / "ds"
    shutil.copytree(DATA, root)
    poses, dets = _results_and_detections(root)
    pred = tmp / "pred"
    pred.mkdir()
    csv, segm = pred / "m_ds-test.csv", pred / "segmentation.json"
    save_results_csv(csv, poses)
    save_detections(segm, dets)
    (pred / "run.json").write_text(json.dumps({"complete": True}))
    targets24 = tmp / "test_targets_bop24.json"
    targets24.write_text(json.dumps([{"scene_id": 0, "im_id": i} for i in (0, 1)]))
    scores = evaluate_results(root, "test", csv, segmentation_json=segm, targets_json=targets24, progress=False)
    return root, dets, scores


def test_reference_2d_path_gives_the_stored_numbers(scored):
    root, dets, _ = scored
    assert _toolkit_2d(root, dets, "bbox") == pytest.approx((REF_2D["bbox_AP"], REF_2D["bbox_AP50"]), abs=1e-12)
    assert _toolkit_2d(root, dets, "segm") == pytest.approx((REF_2D["segm_AP"], REF_2D["segm_AP50"]), abs=1e-12)


def test_eval_equals_the_stored_numbers(scored):
    _, _, scores = scored
    assert scores["bbox"]["box_type"] == "modal"
    assert scores["bbox"]["AP"] == pytest.approx(REF_2D["bbox_AP"], abs=1e-9)
    assert scores["bbox"]["AP50"] == pytest.approx(REF_2D["bbox_AP50"], abs=1e-9)
    assert scores["segm"]["AP"] == pytest.approx(REF_2D["segm_AP"], abs=1e-9)
    assert scores["segm"]["AP50"] == pytest.approx(REF_2D["segm_AP50"], abs=1e-9)
    assert scores["bbox"]["n_ignored"] == 1 and scores["segm"]["n_ignored"] == 1
    for key in ("AR", "AR_VSD", "AR_MSSD", "AR_MSPD"):
        assert scores["bop19"][key] == pytest.approx(REF_6D[key], abs=1e-9), key
    assert scores["bop24"]["bop24_mAP"] == pytest.approx(REF_6D["bop24_mAP"], abs=1e-9)


def test_detector_eval_agrees_with_eval(scored, tmp_path):
    from hccepose.cli import main as cli_main

    root, dets, scores = scored
    save_detections(tmp_path / "d.json", dets)
    out = tmp_path / "det.json"
    assert cli_main(["detector", "eval", "--dataset", str(root), "--split", "test", "--detections",
                     str(tmp_path / "d.json"), "--targets", "--out", str(out)]) == 0
    det = json.loads(out.read_text())
    assert det["AP"] == pytest.approx(scores["bbox"]["AP"], abs=1e-12)
    assert det["segm"]["AP"] == pytest.approx(scores["segm"]["AP"], abs=1e-12)
    assert det["bbox_visib"]["AP"] != pytest.approx(det["AP"], abs=1e-6)  # the +1 px widths matter here
    assert det["leaderboard"] == "bbox_amodal" and det["box_type"] == "modal"  # the toolkit's default: amodal
    assert scores["bbox"]["leaderboard"] == "bbox_amodal" and 0.0 <= det["bbox_amodal"]["AP"] <= 1.0

"""Re-solve a demo's GT-box coordinate maps with the first-round PnP scoring ("count") and the current one
("marginal"), same maps, same run: ADD(-S) recall at 0.1 d, wrong poses reported as success, the confidence's
ROC AUC for "ADD(-S) < 0.1 d", and the ``min_confidence`` a split's maps would choose. Prints one JSON object.

    python benchmarks/pnp_on_demo.py /tmp/demo_s0                      # its test split (predictions_oracle)
    python benchmarks/pnp_on_demo.py /tmp/demo_s0 /tmp/demo_s1 --split val --maps-name val_oracle

``--maps-name NAME``: the maps are in DEMO/NAME/coords (default ``predictions_oracle``, the demo's own GT-box
predictions of the test split); ``--maps-root R`` reads them from R/<demo folder name>/NAME/coords instead (maps
made elsewhere, e.g. ``hccepose predict --dataset DEMO/dataset --split val --gt-boxes --checkpoints
DEMO/run/last.pt --out R/<demo>/val_oracle``: the demos' folders are read-only). Several demos: each one's
figures and the pooled ones.

``choose_min_confidence``: the largest confidence level (rounded down to 0.005) that keeps ``KEEP_RIGHT`` (99 %)
of the split's right poses (ADD(-S) < 0.1 d) of the current scoring; choose it on ``--split val``, never on test.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from pnp import roc_auc  # noqa: E402

from hccepose.bop.coordinate_maps import load_coordinate_maps  # noqa: E402
from hccepose.bop.models_dir import load_models_dir  # noqa: E402
from hccepose.bop.scene_files import load_scene_gt  # noqa: E402
from hccepose.core.geometry import crop_pixel_grid  # noqa: E402
from hccepose.evaluate.pose_errors import add, adi  # noqa: E402
from hccepose.pnp import SCORINGS, solve_pose  # noqa: E402

#: ``choose_min_confidence`` keeps this share of the right poses.
KEEP_RIGHT = 0.99


def solve_demo(demo: Path, maps_dir: Path, split: str) -> dict[str, list[tuple[float, bool, float]]]:
    """Per scoring, (ADD(-S) / d, success, confidence) of every map in ``maps_dir`` (inf error without a pose)."""
    files = sorted(maps_dir.glob("*.npz"))
    if not files:
        sys.exit(f"{maps_dir}: no coordinate maps (run the demo, or predict with --gt-boxes, first)")
    dataset = demo / "dataset"
    meshes, infos = load_models_dir(dataset / "models")
    scene_gt: dict[int, dict] = {}
    rows: dict[str, list[tuple[float, bool, float]]] = {s: [] for s in SCORINGS}
    for f in files:
        m = load_coordinate_maps(f)
        if m.scene_id not in scene_gt:
            scene_gt[m.scene_id] = load_scene_gt(dataset / split / f"{m.scene_id:06d}" / "scene_gt.json")
        instances = [g for g in scene_gt[m.scene_id][m.im_id] if g.obj_id == m.obj_id]
        info, vertices = infos[m.obj_id], meshes[m.obj_id].vertices
        points = vertices[:: max(1, len(vertices) // 2000)]
        error = adi if info.is_symmetric else add
        grid = crop_pixel_grid(m.crop, m.mask.shape[0])
        threshold = max(2.0, 1.5 * m.crop.side / m.mask.shape[0])  # the Estimator's default inlier threshold
        for scoring in rows:
            r = solve_pose(m.mask, m.front_xyz, m.back_xyz, grid, m.K, threshold_px=threshold, rng=0,
                           scoring=scoring)
            e = min(error(r.R, r.t, g.R, g.t, points) for g in instances) / info.diameter \
                if np.isfinite(r.R).all() else np.inf
            rows[scoring].append((e, bool(r.success), float(r.confidence)))
    return rows


def choose_min_confidence(confidence: np.ndarray, right: np.ndarray, keep: float = KEEP_RIGHT) -> float | None:
    """The largest level (a multiple of 0.005) at which at least ``keep`` of the right poses have confidence >= it."""
    c = np.sort(np.asarray(confidence, np.float64)[np.asarray(right, bool)])
    if c.size == 0:
        return None
    level = c[int(np.floor((1.0 - keep) * c.size))]  # at least `keep` of them are >= this
    return float(np.floor(level / 0.005) * 0.005)


def summary(rows: dict[str, list[tuple[float, bool, float]]]) -> dict:
    out: dict = {"estimates": len(rows[SCORINGS[0]])}
    for scoring, rr in rows.items():
        e, s, c = (np.array(v) for v in zip(*rr))
        ok = e < 0.1
        out[scoring] = {"add_s_recall_0.1d": float(np.mean(ok & s)), "success_rate": float(s.mean()),
                        "wrong_reported_as_success": int((s & ~ok).sum()), "confidence_roc_auc": roc_auc(c, ok),
                        "choose_min_confidence": choose_min_confidence(c, ok)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("demos", type=Path, nargs="+", help="demo output folders (hccepose demo --out)")
    ap.add_argument("--split", default="test", help="the split the maps are of (its scene_gt.json) [test]")
    ap.add_argument("--maps-name", default="predictions_oracle", help="prediction folder holding coords/")
    ap.add_argument("--maps-root", type=Path, help="read R/<demo name>/<maps-name>/coords instead")
    args = ap.parse_args()
    out: dict = {"split": args.split, "demos": {}}
    pooled: dict[str, list] = {s: [] for s in SCORINGS}
    for demo in args.demos:
        root = args.maps_root / demo.name if args.maps_root else demo
        rows = solve_demo(demo, root / args.maps_name / "coords", args.split)
        out["demos"][str(demo)] = summary(rows)
        for s in SCORINGS:
            pooled[s] += rows[s]
    if len(args.demos) > 1:
        out["pooled"] = summary(pooled)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

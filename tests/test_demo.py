"""The demo at tiny sizes: every stage runs, outputs land where the README says, a second run reuses the cached
dataset and checkpoint, --fresh rebuilds."""

from __future__ import annotations

import json

from hccepose.demo import DemoConfig, run_demo


def test_demo_runs_and_caches(tmp_path):
    cfg = DemoConfig(out=str(tmp_path / "demo"), minutes=0.03, train_scenes=1, test_scenes=1, images_per_scene=2,
                     test_images_per_scene=2, width=160, height=120, batch_size=2, workers=0, loader_workers=0,
                     progress=False)
    first = run_demo(cfg)
    out = tmp_path / "demo"
    assert first["synth"]["cached"] is False and first["training"]["cached"] is False
    scores = json.loads((out / "scores.json").read_text())
    for key in ("bop19", "add_s", "adi", "coords", "segm", "per_object"):
        assert key in scores
    assert 0.0 <= scores["bop19"]["AR"] <= 1.0
    assert (out / "report" / "index.html").is_file()
    mtime = (out / "run" / "last.pt").stat().st_mtime
    second = run_demo(cfg)
    assert second["synth"]["cached"] is True and second["training"]["cached"] is True
    assert (out / "run" / "last.pt").stat().st_mtime == mtime
    cfg.fresh = True
    third = run_demo(cfg)
    assert third["synth"]["cached"] is False and third["training"]["cached"] is False

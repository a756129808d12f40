"""A training (pose or detector) stopped by SIGTERM / Ctrl-C writes its final last.pt and a ``stopped`` record
(signal, step) in metrics.jsonl and exits 128 + 15; a time-budgeted run's progress keeps a fixed step total, the
budget apart."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from tiny import tiny_dataset

from hccepose.train.logs import ProgressBar


def _records(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_sigterm_leaves_a_final_checkpoint_and_a_stopped_record(tmp_path):
    root = tiny_dataset(tmp_path / "ds", {"train_pbr": 1}, images_per_scene=2, width=96, height=72, distractors=0)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "hccepose.cli", "train", "--dataset", str(root), "--obj-id", "1", "--preset", "small",
           "--input-size", "32", "--batch-size", "2", "--iterations", "100000", "--workers", "0", "--log-interval",
           "1", "--checkpoint-interval", "100000", "--no-tensorboard", "--no-progress", "--threads", "1",
           "--out", str(out)]
    records, stopped, output = _stop_after_two_steps(cmd, out, signal.SIGTERM)
    from hccepose.model import load_checkpoint

    assert load_checkpoint(out / "last.pt").step == stopped["step"]  # the final checkpoint, at the stop
    summary = json.loads([ln for ln in output.splitlines() if ln.startswith("{")][-1])
    assert summary["status"] == "stopped" and summary["signal"] == "SIGTERM"


def _stop_after_two_steps(cmd: list[str], out: Path, sig: signal.Signals) -> tuple[list, dict, str]:
    """Run a training command, send ``sig`` once it logged step 2, and check the exit code and the records:
    the metrics records, the one ``stopped`` record and the command's output."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.monotonic() + 120
        while not [r for r in _records(out / "metrics.jsonl") if r["kind"] == "train" and r["step"] >= 2]:
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.monotonic() < deadline, "training did not start"
            time.sleep(0.2)
        proc.send_signal(sig)
        output = proc.communicate(timeout=120)[0].decode()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + sig, output
    records = _records(out / "metrics.jsonl")
    stopped = [r for r in records if r["kind"] == "stopped"]
    assert len(stopped) == 1 and stopped[0]["signal"] == sig.name, records[-3:]
    assert records[-1]["kind"] == "end" and records[-1]["status"] == "stopped"
    assert 2 <= stopped[0]["step"] < 100000
    return records, stopped[0], output


def test_sigterm_stops_the_detector_trainer_with_its_checkpoint_and_record(tmp_path):
    root = tiny_dataset(tmp_path / "ds", {"train_pbr": 1}, images_per_scene=2, width=96, height=72, distractors=0)
    out = tmp_path / "det"
    cmd = [sys.executable, "-m", "hccepose.cli", "detector", "train", "--dataset", str(root), "--batch-size", "2",
           "--iterations", "100000", "--workers", "0", "--log-interval", "1", "--checkpoint-interval", "100000",
           "--no-tensorboard", "--no-progress", "--threads", "1", "--device", "cpu", "--out", str(out)]
    records, stopped, output = _stop_after_two_steps(cmd, out, signal.SIGINT)
    from hccepose.detect.checkpoint import load_detector_checkpoint

    ckpt = load_detector_checkpoint(out)
    assert ckpt["step"] == stopped["step"] and ckpt["status"] == "stopped"  # the final checkpoint, at the stop
    summary = json.loads([ln for ln in output.splitlines() if ln.startswith("{")][-1])
    assert summary["status"] == "stopped" and summary["signal"] == "SIGINT"


def test_time_budget_bar_keeps_its_step_total_and_shows_the_budget(caplog):
    now = [0.0]
    bar = ProgressBar(False, 1000, 0, "train", log_seconds=1.0, clock=lambda: now[0], budget_minutes=2.0)
    for _ in range(10):
        now[0] += 6.0
        bar.update(0.5)
    assert bar.total == 1000
    line = bar.line(0.5, now[0])
    assert "step 10/1000 (1.0 %)" in line and "budget 1.0/2 min" in line, line
    plain = ProgressBar(False, 50, 0, "train", clock=lambda: 0.0)
    assert "budget" not in plain.line(None, 1.0)


@pytest.mark.parametrize("name,code", [("SIGTERM", 143), ("SIGINT", 130), (None, 1)])
def test_exit_code_of_a_stop(name, code):
    from hccepose.train.stop import exit_code

    assert exit_code(name) == code

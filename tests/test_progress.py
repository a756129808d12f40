"""The training progress's expected-time line: measured after the warm-up steps, printed once."""

import logging

from hccepose.train.logs import ESTIMATE_SKIP, ESTIMATE_STEPS, ProgressBar


def test_expected_time_line_uses_the_steps_after_warmup(caplog):
    now = [0.0]
    bar = ProgressBar(False, 1025, 0, "detector", log_seconds=1e9, clock=lambda: now[0])
    with caplog.at_level(logging.INFO, logger="hccepose.train.logs"):
        for step in range(1, 200):
            now[0] += 10.0 if step <= ESTIMATE_SKIP else 0.5  # slow warm-up steps, then 2 steps/s
            bar.update(0.1)
    lines = [r.getMessage() for r in caplog.records if "expected" in r.getMessage()]
    assert lines == [bar.estimate]
    left = 1025 - ESTIMATE_SKIP - ESTIMATE_STEPS
    assert bar.estimate == (f"detector: 2.00 steps/s over steps 6-25, expected {left / 2 / 60:.1f} min for the "
                            f"remaining {left} steps")


def test_no_expected_time_for_a_run_shorter_than_the_measurement():
    now = [0.0]
    bar = ProgressBar(False, ESTIMATE_SKIP + ESTIMATE_STEPS, 0, "train", clock=lambda: now[0])
    for _ in range(ESTIMATE_SKIP + ESTIMATE_STEPS):
        now[0] += 1.0
        bar.update(None)
    assert bar.estimate is None

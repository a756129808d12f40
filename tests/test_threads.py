"""core.threads: --threads parsing and the governor that picks the faster thread count under load."""

from __future__ import annotations

import logging

import pytest

from hccepose.core.errors import ConfigError
from hccepose.core.threads import ThreadGovernor, parse_threads, set_threads, usable_cores


class FakeMachine:
    """A loop whose step time depends on the thread count and on whether other processes load the CPU:
    idle, 2 threads take 1.0 s and 1 thread 1.6 s; loaded, 2 threads take 5.0 s and 1 thread 2.4 s."""

    def __init__(self) -> None:
        self.now, self.threads, self.loaded, self.applied = 0.0, None, False, []

    def apply(self, n: int) -> int:
        self.threads = n
        self.applied.append(n)
        return n

    def clock(self) -> float:
        return self.now

    def step(self) -> None:
        table = {(2, False): 1.0, (1, False): 1.6, (2, True): 5.0, (1, True): 2.4}
        self.now += table[(self.threads, self.loaded)]


def run(gov: ThreadGovernor, machine: FakeMachine, seconds: float) -> dict[int, float]:
    """Step for ``seconds`` of fake time; returns the time spent per thread count."""
    spent = {1: 0.0, 2: 0.0}
    end = machine.now + seconds
    while machine.now < end:
        before, n = machine.now, machine.threads
        machine.step()
        spent[n] += machine.now - before
        gov.step_done()
    return spent


def governor(machine: FakeMachine, **kw) -> ThreadGovernor:
    return ThreadGovernor(cores=2, window_s=10.0, reprobe_s=120.0, apply=machine.apply, clock=machine.clock, **kw)


def test_governor_keeps_all_cores_on_an_idle_machine():
    m = FakeMachine()
    gov = governor(m)
    spent = run(gov, m, 600.0)
    assert m.applied[0] == 2 and gov.threads == 2
    assert spent[2] / 600.0 > 0.85  # probes of one thread are short and rare
    assert gov.summary()["steps_per_s"] == {"1": pytest.approx(1 / 1.6, rel=0.1), "2": pytest.approx(1.0, rel=0.1)}


def test_governor_moves_to_one_thread_when_the_machine_gets_busy_and_back_when_it_is_idle(caplog):
    m = FakeMachine()
    gov = governor(m)
    run(gov, m, 100.0)
    assert gov.threads == 2
    m.loaded = True
    with caplog.at_level(logging.WARNING, logger="hccepose.core.threads"):
        spent = run(gov, m, 600.0)
    assert gov.threads == 1 and spent[1] / 600.0 > 0.8
    assert any("compete for the CPU" in r.message for r in caplog.records)
    m.loaded = False
    spent = run(gov, m, 600.0)
    assert gov.threads == 2 and spent[2] > spent[1]


def test_fixed_thread_count_never_changes_but_still_warns(caplog):
    m = FakeMachine()
    gov = governor(m, fixed=2)
    run(gov, m, 50.0)
    m.loaded = True
    with caplog.at_level(logging.WARNING, logger="hccepose.core.threads"):
        run(gov, m, 200.0)
    assert m.applied == [2] and not gov.adaptive
    assert [r.message for r in caplog.records if "compete" in r.message]


@pytest.mark.parametrize("value, expected", [("auto", None), (None, None), ("AUTO", None), ("3", 3), (1, 1)])
def test_parse_threads(value, expected):
    assert parse_threads(value) == expected


@pytest.mark.parametrize("value", ["0", "-1", "two", "1.5", 2.5])
def test_parse_threads_rejects_bad_values(value):
    with pytest.raises(ConfigError, match="^threads: must be 'auto' or a positive integer") as e:
        parse_threads(value)
    assert e.value.field == "threads"


def test_set_threads_in_a_forked_process_after_the_parent_used_threads_does_not_hang():
    """A DDP rank or loader worker is a forked process: setting threads there must not deadlock (OpenCV's
    setNumThreads and numba's OpenMP start-up do, after the parent ran their thread pools)."""
    import multiprocessing as mp

    import cv2
    import numpy as np
    import torch

    cv2.GaussianBlur(np.zeros((1000, 1000, 3), np.uint8), (31, 31), 5)
    torch.ones(512, 512) @ torch.ones(512, 512)
    proc = mp.get_context("fork").Process(target=set_threads, args=(1,))
    proc.start()
    proc.join(timeout=30)
    if proc.exitcode is None:
        proc.kill()
    assert proc.exitcode == 0


def test_set_threads_sets_torch():
    import torch

    before = torch.get_num_threads()
    try:
        assert set_threads(1) == 1 and torch.get_num_threads() == 1
    finally:
        set_threads(before)
    assert usable_cores() >= 1


def test_training_governor_leaves_a_core_to_each_loader_worker():
    """On a CPU, ``auto`` starts from torch's count less one thread per data-loading worker (never below 1);
    a fixed count and a GPU keep their count."""
    import torch

    from hccepose.train.run import thread_governor

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(4)
        cpu = torch.device("cpu")
        assert thread_governor("auto", cpu, workers=0).candidates == [4, 1]
        assert thread_governor("auto", cpu, workers=1).candidates == [3, 1]
        assert thread_governor("auto", cpu, workers=6).candidates == [1]
        assert thread_governor("2", cpu, workers=1).candidates == [2]
        torch.set_num_threads(4)  # a governor applies its count when it is made
        assert thread_governor("auto", torch.device("cuda"), workers=3).candidates == [4]
    finally:
        torch.set_num_threads(before)


def _passive_in_fresh_process(env_value: str | None) -> str:
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if env_value is not None:
        env["OMP_WAIT_POLICY"] = env_value
    code = ("import os, sys; from hccepose.core.threads import prefer_passive_waiting as p; "
            "assert 'torch' not in sys.modules; r = p(); print(r, os.environ.get('OMP_WAIT_POLICY'))")
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_passive_waiting_is_set_before_torch_starts_unless_the_user_chose():
    assert _passive_in_fresh_process(None) == "True PASSIVE"
    assert _passive_in_fresh_process("ACTIVE") == "False ACTIVE"
    assert _passive_in_fresh_process("passive") == "True passive"


def test_passive_waiting_is_not_claimed_once_torch_runs(monkeypatch):
    import os

    import torch  # noqa: F401

    from hccepose.core.threads import prefer_passive_waiting

    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    assert prefer_passive_waiting() is False
    assert "OMP_WAIT_POLICY" not in os.environ

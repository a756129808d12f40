"""The one device resolver: the strings it returns and the field its errors name."""

import pytest
import torch

from hccepose.core.devices import check_device, resolve_device
from hccepose.core.errors import ConfigError


def test_auto_follows_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == "cpu"
    assert resolve_device("auto", local_rank=1) == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("auto") == "cuda"
    assert resolve_device("auto", local_rank=1) == "cuda:1"


def test_explicit_names_pass_through(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("cpu") == "cpu"
    assert resolve_device("cpu", local_rank=1) == "cpu"
    assert resolve_device("cuda") == "cuda"
    assert resolve_device("cuda", local_rank=1) == "cuda:1"
    assert resolve_device("cuda:1", local_rank=0) == "cuda:1"


@pytest.mark.parametrize("name", ["tpu", "cuda:", "CPU", "cuda:x", ""])
def test_not_a_device_names_the_field(name):
    with pytest.raises(ConfigError) as e:
        resolve_device(name)
    assert e.value.field == "device"


def test_cuda_without_a_gpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match="CUDA is not available") as e:
        resolve_device("cuda")
    assert e.value.field == "device"
    with pytest.raises(ConfigError) as e:
        check_device("cuda:0", field="run.device")
    assert e.value.field == "run.device"
    check_device(None)


def test_gpu_index_beyond_the_machine(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    with pytest.raises(ConfigError, match="1 CUDA device"):
        resolve_device("cuda:3")

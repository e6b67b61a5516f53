"""The ``device`` argument: one check, an input error naming the choices (torch's own errors
were bare RuntimeErrors and AssertionErrors)."""

from __future__ import annotations

import pytest
import torch

from trailblazer.devices import torch_device
from trailblazer.errors import InputError
from trailblazer.models.files import load_costmap_model
from trailblazer.training.trainer import TrainConfig, Trainer


def test_cpu_is_a_device() -> None:
    assert torch_device("cpu") == torch.device("cpu")
    assert torch_device(torch.device("cpu")) == torch.device("cpu")


@pytest.mark.parametrize("bad", ["tpu", "gpu", "", "cpu:x", 2.5])
def test_unknown_devices_name_the_choices(bad: object) -> None:
    with pytest.raises(InputError, match="'cpu', 'cuda'.*'mps'"):
        torch_device(bad)


def test_a_device_of_another_kind_is_refused() -> None:
    with pytest.raises(InputError, match="run on cpu, cuda, mps"):
        torch_device("meta")


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA GPU")
def test_cuda_without_a_gpu_says_so() -> None:
    with pytest.raises(InputError, match="sees no CUDA GPU"):
        torch_device("cuda")
    with pytest.raises(InputError, match="sees no CUDA GPU"):
        torch_device("cuda:1")


def test_model_loading_and_training_check_the_device() -> None:
    with pytest.raises(InputError, match="device 'tpu'"):
        load_costmap_model("default", device="tpu")
    with pytest.raises(InputError, match="device 'tpu'"):
        Trainer(TrainConfig(), device="tpu")

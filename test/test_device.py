"""The learner's `device` parameter: validation, and the CPU path unchanged by it."""

from __future__ import annotations

import pytest
import torch

from serl_ros.core.config import ConfigError, from_dict
from serl_ros.core.learner import resolve_device
from serl_ros.core.td3 import TD3
from serl_ros.core.buffers import Batch


@pytest.mark.parametrize("name", ["cpu", "cuda", "cuda:1", "auto"])
def test_device_names_accepted(name):
    assert from_dict({"device": name}).device == name


@pytest.mark.parametrize("name", ["gpu", "cuda:", "CUDA", "cuda:x", ""])
def test_bad_device_names_refused(name):
    with pytest.raises(ConfigError, match="'device'.*cpu, cuda, cuda:N or auto"):
        from_dict({"device": name})


@pytest.mark.skipif(torch.cuda.is_available(), reason="this check is for a machine without a GPU")
def test_cuda_without_a_gpu_is_a_clear_error():
    assert resolve_device("auto") == torch.device("cpu")
    with pytest.raises(ValueError, match="device.*sees no CUDA GPU; use device=cpu or auto"):
        resolve_device("cuda")


def test_explicit_cpu_device_gives_the_same_updates():
    def run(**kw):
        torch.manual_seed(0)
        agent = TD3(3, 2, 1.0, seed=5, **kw)
        g = torch.Generator().manual_seed(1)
        b = Batch(torch.randn(8, 3, generator=g), torch.rand(8, 2, generator=g), torch.randn(8, generator=g),
                  torch.randn(8, 3, generator=g), torch.zeros(8))
        return [float(agent.update(b.obs, b.act, b.rew, b.next_obs, b.done)["critic_loss"]) for _ in range(4)]

    assert run() == run(device="cpu")


def test_batch_to_moves_every_field():
    b = Batch(*(torch.zeros(2, 1) for _ in range(5)))
    moved = b.to("cpu")
    assert all(getattr(moved, f).device.type == "cpu" for f in ("obs", "act", "rew", "next_obs", "done"))

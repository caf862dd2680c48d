"""The compiled TD3 update (core/td3_kernel.cpp through core/kernel.py) against the Python update of
core/td3.py: the same numbers to the bit, update after update, across shapes, policy delays, batch sizes and
a save/load in the middle; and what SERL_ROS_TD3_KERNEL and a machine that cannot build it get."""

import logging
import shutil

import pytest
import torch

from serl_ros.core import kernel
from serl_ros.core.td3 import TD3, TD3Config


@pytest.fixture(scope="module")
def built():
    """The kernel's module (scripts/setup.sh built it; built here if not). Only a machine without a C++
    compiler skips: anywhere else a kernel that does not build is a failure."""
    try:
        return kernel.load()
    except RuntimeError as e:
        if shutil.which("c++") is None and shutil.which("g++") is None:
            pytest.skip(f"no C++ compiler here: {e}")
        raise


def _agent(monkeypatch, choice: str, cfg: TD3Config, seed: int = 5, obs=11, act=3, max_action=1.0) -> TD3:
    monkeypatch.setenv("SERL_ROS_TD3_KERNEL", choice)
    agent = TD3(obs, act, max_action, cfg, seed=seed)
    assert (agent._kernel is not None) == (choice == "cpp")
    return agent


def _batches(n: int, batch: int, obs=11, act=3, max_action=1.0, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [(torch.randn(batch, obs, generator=g), (torch.rand(batch, act, generator=g) * 2 - 1) * max_action,
             torch.randn(batch, generator=g), torch.randn(batch, obs, generator=g),
             (torch.rand(batch, generator=g) < 0.2).float()) for _ in range(n)]


def _same_state(a: TD3, b: TD3) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa["total_updates"] == sb["total_updates"]
    assert torch.equal(sa["generator"], sb["generator"])
    for part in ("actor", "actor_target", "critic", "critic_target"):
        for k, v in sa[part].items():
            assert torch.equal(v, sb[part][k]), (part, k)
    for part in ("actor_opt", "critic_opt"):
        assert sa[part]["state"].keys() == sb[part]["state"].keys(), part
        for i, st in sa[part]["state"].items():
            for k, v in st.items():
                assert torch.equal(v, sb[part]["state"][i][k]), (part, i, k)


def _run_both(py: TD3, cpp: TD3, batches) -> int:
    policy_steps = 0
    for i, x in enumerate(batches):
        rp, rc = py.update(*x), cpp.update(*x)
        assert torch.equal(rp["critic_loss"], rc["critic_loss"]), (i, rp, rc)
        if torch.isnan(rp["actor_loss"]):
            assert torch.isnan(rc["actor_loss"]), (i, rc)
        else:
            policy_steps += 1
            assert torch.equal(rp["actor_loss"], rc["actor_loss"]), (i, rp, rc)
    _same_state(py, cpp)
    return policy_steps


@pytest.mark.parametrize("hidden,delay,max_action", [((256, 256), 2, 1.0), ((32,), 3, 2.5), ((24, 16, 8), 1, 0.4),
                                                      ((8, 8, 8, 8, 8), 2, 1.0)])  # (each layer's buffers its own)
def test_compiled_update_equals_the_python_update_to_the_bit(built, monkeypatch, hidden, delay, max_action):
    cfg = TD3Config(hidden=hidden, policy_delay=delay)
    py, cpp = _agent(monkeypatch, "python", cfg, max_action=max_action), _agent(monkeypatch, "cpp", cfg, max_action=max_action)
    n = 8 if hidden == (256, 256) else 30
    steps = _run_both(py, cpp, _batches(n, 64, max_action=max_action))
    assert steps == n // delay
    # the networks moved (an update that did nothing would also be "equal")
    assert not torch.equal(py.actor.net[0].weight, TD3(11, 3, max_action, cfg, seed=5).actor.net[0].weight)


def test_compiled_update_follows_a_batch_size_change_and_a_load(built, monkeypatch):
    cfg = TD3Config(hidden=(32, 32))
    py, cpp = _agent(monkeypatch, "python", cfg), _agent(monkeypatch, "cpp", cfg)
    _run_both(py, cpp, _batches(5, 48, seed=1))
    _run_both(py, cpp, _batches(5, 16, seed=2))  # the workspace's buffers are resized
    # a resumed agent (new parameters' values, new Adam moments) goes on as the uninterrupted one
    resumed = _agent(monkeypatch, "cpp", cfg, seed=99)
    resumed.load_state_dict(cpp.state_dict())
    later = _batches(7, 48, seed=3)
    _run_both(py, resumed, later)
    # the agent it was loaded from did not take those steps (load_state_dict copied, did not share)
    assert not torch.equal(cpp.actor.net[0].weight, resumed.actor.net[0].weight)


def test_no_kernel_on_request_and_a_wrong_choice_is_named(monkeypatch):
    monkeypatch.setenv("SERL_ROS_TD3_KERNEL", "python")
    assert kernel.kernel_for(torch.device("cpu")) is None
    monkeypatch.setenv("SERL_ROS_TD3_KERNEL", "fast")
    with pytest.raises(ValueError, match=r"SERL_ROS_TD3_KERNEL='fast'.*auto, cpp, python"):
        TD3(3, 1, 1.0, TD3Config(hidden=(4,)))


def test_a_machine_that_cannot_build_it_runs_the_python_update_or_says_why(monkeypatch, tmp_path, caplog):
    # a fresh process's view: nothing built in a new kernel folder, and no compiler
    monkeypatch.setattr(kernel, "_cache", {})
    monkeypatch.setenv("SERL_ROS_KERNEL_DIR", str(tmp_path))
    monkeypatch.setenv("CXX", "no-such-compiler")
    monkeypatch.setenv("SERL_ROS_TD3_KERNEL", "cpp")
    with pytest.raises(RuntimeError, match=r"SERL_ROS_TD3_KERNEL=cpp: building the TD3 kernel needs a C\+\+ compiler \('no-such-compiler'"):
        kernel.kernel_for(torch.device("cpu"))
    monkeypatch.setenv("SERL_ROS_TD3_KERNEL", "auto")
    with caplog.at_level(logging.WARNING, logger="serl_ros.kernel"):
        a = TD3(3, 1, 1.0, TD3Config(hidden=(4,)))
        b = TD3(3, 1, 1.0, TD3Config(hidden=(4,)))
    assert a._kernel is None and b._kernel is None
    warned = [r.getMessage() for r in caplog.records if r.name == "serl_ros.kernel"]
    assert len(warned) == 1 and "Python update" in warned[0] and "no-such-compiler" in warned[0], warned
    out = a.update(*_batches(1, 4, obs=3, act=1)[0])
    assert torch.isfinite(out["critic_loss"])
    assert not list(tmp_path.rglob("*.so"))


def test_a_copied_agent_goes_on_the_same_and_on_its_own(built, monkeypatch):
    import copy

    a = _agent(monkeypatch, "cpp", TD3Config(hidden=(16, 16)))
    b = copy.deepcopy(a)
    assert b._workspace is not a._workspace
    _run_both(a, b, _batches(4, 32))
    w, w_target = b.actor.net[0].weight.clone(), b.critic_target.weights[0].clone()
    for x in _batches(2, 32, seed=4):
        a.update(*x)
    assert torch.equal(b.actor.net[0].weight, w) and torch.equal(b.critic_target.weights[0], w_target)
    assert not torch.equal(a.actor.net[0].weight, w)

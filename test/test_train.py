"""The generation loop and `serl-train`: variants, the run directory, reproducibility, resume, bad input."""

import csv
import math

import numpy as np
import pytest
import torch

from serl_ros.core.metrics import METRIC_COLUMNS, TIMING_COLUMNS
from serl_ros.train import main

TINY = [
    "env_id=Hopper-v5", "total_frames=1500", "max_episode_steps=60", "population_size=4", "elites=1",
    "hidden_sizes=[32,32]", "batch_size=32", "learning_starts=200", "n_m=32", "go_steps=5", "go_batch=32",
    "test_every=500", "test_episodes=2", "ppo_steps_per_update=4", "ppo_minibatch=2",
    "rb_rl_size=3000", "rb_pop_size=3000", "individual_buffer_size=500", "torch_threads=1",
]


def _args(run_dir, *extra):
    out = []
    for s in TINY + list(extra):
        out += ["--set", s]
    return out + ["--run-dir", str(run_dir), "--quiet"]


def _rows(run_dir):
    with open(run_dir / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def _algorithmic(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("ref") / "run"
    assert main(_args(d, "variant=serl_os_ef", "seed=3")) == 0
    return d


def test_run_directory_contents(reference_run):
    rows = _rows(reference_run)
    assert list(rows[0].keys()) == METRIC_COLUMNS
    assert int(rows[-1]["frames"]) >= 1500 and int(rows[-2]["frames"]) < 1500
    assert rows[-1]["test_score"] != ""  # the last generation always tests
    for r in rows:
        assert int(r["filter_accepted"]) <= int(r["filter_total"])
        assert r["operator_sub1"] in ("opm", "go") and r["operator_sub2"] in ("opm", "go")
        # eq. 25 with k = 0.2 at the frames reached before training: m ∈ [0, 0.2]
        assert 0.0 <= float(r["m"]) <= 0.2
    assert sum(int(r["updates"]) for r in rows) > 0
    assert (reference_run / "learning_curve.png").stat().st_size > 1000
    ckpt = torch.load(reference_run / "checkpoint.pt", weights_only=True)
    assert ckpt["format"] == "serl_ros-checkpoint" and ckpt["trainer"]["loop"]["frames"] == int(rows[-1]["frames"])
    assert "variant: serl_os_ef" in (reference_run / "config.yaml").read_text()


def test_same_seed_same_metrics(reference_run, tmp_path):
    d = tmp_path / "again"
    assert main(_args(d, "variant=serl_os_ef", "seed=3")) == 0
    assert _algorithmic(_rows(d)) == _algorithmic(_rows(reference_run))


def test_resume_matches_uninterrupted(reference_run, tmp_path):
    d = tmp_path / "split"
    assert main(_args(d, "variant=serl_os_ef", "seed=3") + ["--generations", "3"]) == 0
    assert len(_rows(d)) == 3
    assert main(["--resume", str(d), "--quiet"]) == 0
    assert _algorithmic(_rows(d)) == _algorithmic(_rows(reference_run))
    a = torch.load(d / "checkpoint.pt", weights_only=True)["trainer"]
    b = torch.load(reference_run / "checkpoint.pt", weights_only=True)["trainer"]
    for x, y in zip(a["learner"]["td3"]["actor"].values(), b["learner"]["td3"]["actor"].values()):
        assert torch.equal(x, y)
    for pa, pb in zip(a["evolution"]["population"], b["evolution"]["population"]):
        for x, y in zip(pa.values(), pb.values()):
            assert torch.equal(x, y)


def _tb_matches_metrics(run_dir) -> None:
    """TensorBoard's view of the run (tb/, read with its EventAccumulator) is metrics.csv: each numeric column a
    scalar tag with one value per generation, at step = frames, equal to the CSV's value (float32)."""
    from serl_ros.tblog import read_scalars

    rows, tb = _rows(run_dir), read_scalars(run_dir)
    numeric = {c for c in METRIC_COLUMNS if c != "frames" and any(_is_number(r[c]) for r in rows)}
    assert set(tb) == numeric, (sorted(set(tb) ^ numeric))
    for tag in numeric:
        want = [(int(r["frames"]), float(r[tag])) for r in rows if _is_number(r[tag])]
        got = tb[tag]
        assert [s for s, _ in got] == [s for s, _ in want], tag
        assert np.allclose([v for _, v in got], [v for _, v in want], rtol=1e-6, atol=1e-6), tag


def _is_number(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def test_tensorboard_events_are_the_metrics(reference_run):
    _tb_matches_metrics(reference_run)


def test_tensorboard_drops_what_a_resumed_run_runs_again(reference_run, tmp_path):
    """A run whose metrics.csv went past its checkpoint (a crash after generation 5, checkpoint of generation
    3): the resumed run cuts both back, and TensorBoard shows each generation once, the rerun's values."""
    import shutil

    d = tmp_path / "crashed"
    assert main(_args(d, "variant=serl_os_ef", "seed=3") + ["--generations", "3"]) == 0
    shutil.copy(d / "checkpoint.pt", tmp_path / "gen3.pt")
    assert main(["--resume", str(d), "--quiet", "--generations", "2"]) == 0  # 2 more: generations 4 and 5
    assert len(_rows(d)) == 5
    for name in ("checkpoint.pt", "checkpoint.prev.pt"):  # as if generations 4 and 5 were never checkpointed
        shutil.copy(tmp_path / "gen3.pt", d / name)
    assert main(["--resume", str(d), "--quiet"]) == 0
    assert _algorithmic(_rows(d)) == _algorithmic(_rows(reference_run))
    _tb_matches_metrics(d)


def test_pderl_same_seed_same_metrics_and_resume_matches_uninterrupted(tmp_path):
    ref, again, split = tmp_path / "ref", tmp_path / "again", tmp_path / "split"
    assert main(_args(ref, "variant=pderl", "seed=4")) == 0
    assert main(_args(again, "variant=pderl", "seed=4")) == 0
    assert main(_args(split, "variant=pderl", "seed=4") + ["--generations", "2"]) == 0
    assert main(["--resume", str(split), "--quiet"]) == 0
    expected = _algorithmic(_rows(ref))
    assert len(expected) >= 3 and _algorithmic(_rows(again)) == expected and _algorithmic(_rows(split)) == expected
    assert sum(int(r["distilled"]) for r in expected) > 0 and sum(int(r["mutated"]) for r in expected) > 0


@pytest.mark.parametrize("variant", ["td3", "operl", "gerl", "erl_os", "pderl"])
def test_variants_are_configurations_of_one_loop(variant, tmp_path):
    d = tmp_path / variant
    assert main(_args(d, f"variant={variant}", "total_frames=700")) == 0
    rows = _rows(d)
    if variant == "td3":
        assert all(r["fitness_best"] == "" and r["filter_total"] == "0" for r in rows)
        assert all(r["operator_sub1"] == "" for r in rows)
    else:
        # without the filter every population trajectory is admitted
        assert all(r["filter_accepted"] == r["filter_total"] != "0" for r in rows)
    if variant == "operl":
        assert {(r["operator_sub1"], r["operator_sub2"]) for r in rows} == {("opm", "opm")}
    if variant == "gerl":
        assert {(r["operator_sub1"], r["operator_sub2"]) for r in rows} == {("go", "go")}
    if variant == "pderl":  # its own epoch, no operator selection; the RL actor is never evaluated (no rl_fitness)
        assert all(r["operator_sub1"] == "" and r["rl_fitness"] == "" and r["synced"] == "1" for r in rows)
        assert "eval_episodes: 3" in (d / "config.yaml").read_text()  # PDERL's Hopper setting


def test_filter_rejects_trajectories_of_poor_individuals(reference_run):
    rows = _rows(reference_run)
    assert sum(int(r["filter_total"]) - int(r["filter_accepted"]) for r in rows) > 0


@pytest.mark.parametrize(
    "setting, words",
    [
        ("beta=1.5", ["beta", "0 < beta < 1"]),
        ("beta=0", ["beta"]),
        ("k=-0.1", ["'k'", "0 <= k <= 1"]),
        ("population_size=1", ["population_size", ">= 2"]),
        ("variant=pdrl", ["variant", "serl_os_ef"]),
        ("betta=0.3", ["unknown parameter", "did you mean 'beta'"]),
        ("seed=abc", ["seed", "int"]),
        ("env_id=NoSuchEnv-v0", ["env_id", "NoSuchEnv-v0", "Hopper-v5"]),
        ("env_id=CartPole-v1", ["env_id", "Box"]),
        ("elites=4", ["elites", "population_size"]),
        ("sigma=nan", ["sigma"]),
        # the node system's parameters (config.SYSTEM) are checked too: one YAML serves serl-train and the nodes
        ("worker_timeout=-1", ["worker_timeout", "must be > 0", "rollout worker is lost"]),
        ("restart_limit=1.5", ["restart_limit", "not a int"]),
        ("sync_mode=fast", ["sync_mode", "strict or async"]),
    ],
)
def test_bad_parameters_are_refused_before_running(setting, words, tmp_path, capsys):
    d = tmp_path / "bad"
    assert main(_args(d, setting)) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, (w, err)
    assert not d.exists()


@pytest.mark.parametrize("resume", [False, True])
def test_a_wrong_td3_kernel_choice_is_refused_before_running(resume, reference_run, tmp_path, capsys, monkeypatch):
    """SERL_ROS_TD3_KERNEL (core/kernel.py) is checked with the parameters: exit 2, a line naming it and its
    choices, no run directory made and none touched."""
    monkeypatch.setenv("SERL_ROS_TD3_KERNEL", "fast")
    d = tmp_path / "bad"
    before = sorted(p.name for p in reference_run.iterdir()) if resume else None
    assert main(["--resume", str(reference_run)] if resume else _args(d)) == 2
    err = capsys.readouterr().err
    assert "SERL_ROS_TD3_KERNEL='fast': must be one of auto, cpp, python" in err, err
    assert not d.exists()
    if resume:
        assert sorted(p.name for p in reference_run.iterdir()) == before


def test_missing_config_file(tmp_path, capsys):
    assert main(["--config", str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml" in capsys.readouterr().err


def test_resume_refuses_a_bad_checkpoint(tmp_path, capsys):
    d = tmp_path / "corrupt"
    d.mkdir()
    (d / "checkpoint.pt").write_bytes(b"not a checkpoint")
    assert main(["--resume", str(d)]) == 2
    assert "corrupt" in capsys.readouterr().err
    assert (d / "checkpoint.pt").read_bytes() == b"not a checkpoint"


def test_existing_run_directory_is_not_overwritten(reference_run, capsys):
    before = (reference_run / "metrics.csv").read_text()
    assert main(_args(reference_run)) == 2
    assert "--resume" in capsys.readouterr().err
    assert (reference_run / "metrics.csv").read_text() == before


def test_td3_learns_inverted_pendulum(tmp_path):
    """A cheap learning signal (learning results come from benchmarks/bench_learning.py): TD3 on
    InvertedPendulum-v5 goes from falling at once (test score ~2) to balancing 15 times longer within 8,000
    frames. (Seeds 0-3 of this setting reached 59-90 at their best test with the ensemble critic, 67-142 with
    the two-network critic before it: a score here is one chaotic trajectory, so the bar is learning at all.)"""
    d = tmp_path / "ip"
    sets = ["variant=td3", "env_id=InvertedPendulum-v5", "total_frames=8000", "learning_starts=1000",
            "hidden_sizes=[64,64]", "test_every=2000", "torch_threads=1"]
    assert main([x for s in sets for x in ("--set", s)] + ["--run-dir", str(d), "--quiet"]) == 0
    scores = [float(r["test_score"]) for r in _rows(d) if r["test_score"]]
    assert scores[0] < 10 and max(scores[1:]) > 30, scores


def test_sigint_finishes_the_generation_checkpoints_and_resumes(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    d = tmp_path / "sig"
    cmd = [sys.executable, "-m", "serl_ros.train"] + _args(d, "total_frames=100000")
    # output to files, not pipes: nobody reads a pipe while the test waits for the generations
    with open(tmp_path / "out.txt", "w") as fo, open(tmp_path / "err.txt", "w") as fe:
        proc = subprocess.Popen(cmd, cwd=os.path.dirname(os.path.dirname(__file__)), stdout=fo, stderr=fe, text=True)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and not ((d / "metrics.csv").exists() and len(_rows(d)) >= 2):
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        out, err = (tmp_path / "out.txt").read_text(), (tmp_path / "err.txt").read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "stopping after generation" in err and "--resume" in out
    n = len(_rows(d))
    ckpt = torch.load(d / "checkpoint.pt", weights_only=True)
    assert ckpt["trainer"]["loop"]["generation"] == n
    assert main(["--resume", str(d), "--set", f"total_frames={int(_rows(d)[-1]['frames']) + 200}", "--quiet"]) == 0
    assert len(_rows(d)) > n


_FAULTS = """
import ctypes, resource, sys, torch
from serl_ros.core.loop import keep_freed_memory
# glibc's starting point, pinned: blocks from 128 KB up are mapped (its threshold otherwise moves with use,
# which would make the control below depend on the heap's history)
assert ctypes.CDLL("libc.so.6").mallopt(-3, 128 * 1024) == 1
if sys.argv[1] == "keep":
    assert keep_freed_memory() is True
def faults():
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(20):
        blocks = [torch.ones(768, 256) for _ in range(12)]  # 768 KB each, written: GO's temporaries at K = 3
        del blocks
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
faults()
print(faults())
"""


def test_the_training_processes_keep_the_memory_they_free():
    """keep_freed_memory (serl-train and the learner node call it): blocks of a few hundred KB, freed and taken
    again, come back without page faults; with glibc's starting threshold each round maps them afresh. In child
    processes, so this test's own process keeps glibc's defaults."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    n = {mode: int(subprocess.run([sys.executable, "-c", _FAULTS, mode], capture_output=True, text=True, env=env,
                                  check=True).stdout) for mode in ("default", "keep")}
    assert n["default"] > 5000, n  # 20 rounds x 12 blocks x 192 pages
    assert n["keep"] < 100, n

"""serl-suite: the plan, parallel resumable runs, and the tables and plots (numbers worked out by hand)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from serl_ros.core.config import ConfigError
from serl_ros.report import (antmaze_table, collect, curve_on_grid, diagnostics_table, groups, ranks, score_table,
                             timing_table, write_report)
from serl_ros.suite import STATE_FILE, Spec, execute, main, plan

TINY_SETS = ["learning_starts=200", "hidden_sizes=[32, 32]", "population_size=4", "elites=1", "test_every=300",
             "test_episodes=1", "max_episode_steps=60", "batch_size=32", "n_m=32", "go_steps=5", "go_batch=32"]


def test_plan_expands_variants_envs_seeds_and_one_axis_at_a_time():
    specs = plan(["Hopper-v5"], ["td3", "serl_os_ef"], [0, 1], 1000, ["learning_starts=10"], ["k=0.1,0.4", "beta=0.5"])
    assert len(specs) == 2 * 2 * 3
    assert {s.label for s in specs} == {"td3 k=0.1", "td3 k=0.4", "td3 beta=0.5", "serl_os_ef k=0.1", "serl_os_ef k=0.4", "serl_os_ef beta=0.5"}
    s = next(s for s in specs if s.label == "serl_os_ef k=0.4" and s.seed == 1)
    assert s.path(Path("/o")) == Path("/o/runs/Hopper-v5/serl_os_ef__k=0.4/seed1")
    args = s.train_args(threads=1)
    sets = dict(a.split("=", 1) for a in args[1::2])
    assert sets == {"learning_starts": "10", "env_id": "Hopper-v5", "variant": "serl_os_ef", "seed": "1", "total_frames": "1000",
                    "k": "0.4", "torch_threads": "1"}
    # no grid: one run per (variant, env, seed)
    assert [s.label for s in plan(["Hopper-v5"], ["td3"], [0], 10, [], [])] == ["td3"]


@pytest.mark.parametrize("kw, needle", [
    ({"variants": ["sac"]}, "unknown variant 'sac'"),
    ({"sets": ["beta=2"]}, "beta"),
    ({"sets": ["no_such=1"]}, "no_such"),
    ({"grid": ["k"]}, "NAME=V1,V2"),
    ({"grid": ["k=0.1,7"]}, "'k'"),
    ({"frames": 0}, "--frames"),
])
def test_plan_refuses_bad_input_naming_it(kw, needle):
    args = {"envs": ["Hopper-v5"], "variants": ["td3"], "seeds": [0], "frames": 100, "sets": [], "grid": []} | kw
    with pytest.raises(ConfigError, match=needle.replace("[", r"\[")):
        plan(**args)


def test_cli_bad_arguments_exit_2(tmp_path, capsys):
    assert main(["run", str(tmp_path), "--variants", "nope"]) == 2
    assert "unknown variant" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "empty")]) == 2
    assert "no runs under" in capsys.readouterr().err


def test_ranks_by_hand():
    # 30 > 20 = 20 > 10: ranks 1, 2.5, 2.5, 4; a NaN mean ranks last
    assert ranks({"a": 10.0, "b": 20.0, "c": 30.0, "d": 20.0}) == {"c": 1.0, "b": 2.5, "d": 2.5, "a": 4.0}
    assert ranks({"a": float("nan"), "b": 1.0}) == {"b": 1.0, "a": 2.0}


def _fake_run(out: Path, env: str, label: str, seed: int, curve: list[tuple[int, float]], wall: float, extra: dict | None = None):
    variant = label.split(" ")[0]
    d = out / "runs" / env / label.replace(" ", "__") / f"seed{seed}"
    d.mkdir(parents=True)
    (d / STATE_FILE).write_text(json.dumps({"env": env, "variant": variant, "label": label, "seed": seed, "frames": curve[-1][0],
                                            "status": "done"}))
    (d / "config.yaml").write_text(f"/**:\n  ros__parameters:\n    variant: {variant}\n    env_id: {env}\n")
    cols = ["generation", "frames", "wall_s", "test_score", "updates", "time_train", "time_evaluate", "fitness_individuals",
            "filter_total", "filter_accepted", "operator_sub1", "operator_sub2", "rl_fitness", "fitness_best", "fitness_mean"]
    with open(d / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, cols, extrasaction="ignore")
        w.writeheader()
        for i, (fr, sc) in enumerate(curve):
            w.writerow({"generation": i + 1, "frames": fr, "wall_s": wall * (i + 1) / len(curve), "test_score": sc, "updates": 100,
                        "time_train": 1.0, "time_evaluate": 3.0, "fitness_individuals": f"{sc};{sc / 2}", "filter_total": 4,
                        "filter_accepted": 3, "operator_sub1": "opm", "operator_sub2": "go" if i % 2 else "opm", "rl_fitness": sc / 3,
                        "fitness_best": sc, "fitness_mean": sc / 2, **(extra or {})})


def test_tables_by_hand(tmp_path):
    out = tmp_path / "suite"
    for seed, (a, b) in enumerate([(100.0, 300.0), (200.0, 500.0)]):
        _fake_run(out, "Hopper-v5", "td3", seed, [(1000, 1.0), (2000, a)], wall=20.0)
        _fake_run(out, "Hopper-v5", "serl_os_ef", seed, [(1000, 1.0), (2000, b)], wall=40.0)
        _fake_run(out, "Walker2d-v5", "td3", seed, [(2000, 50.0 + seed)], wall=10.0)
        _fake_run(out, "Walker2d-v5", "serl_os_ef", seed, [(2000, 40.0)], wall=10.0)
        _fake_run(out, "AntMaze_UMaze-v5", "serl_os_ef", seed, [(2000, [0.2, 0.6][seed])], wall=10.0)
    (out / "runs" / "Hopper-v5" / "td3" / "seed9").mkdir()
    (out / "runs" / "Hopper-v5" / "td3" / "seed9" / STATE_FILE).write_text(json.dumps({"status": "running"}))
    runs, notes = collect(out)
    assert len(runs) == 10 and len(notes) == 1 and "not finished" in notes[0]
    g = groups(runs)
    header, rows, recs = score_table(g, ["Hopper-v5", "Walker2d-v5"])
    # Hopper: td3 finals 100, 200 → 150 ± 50 (population std); serl 300, 500 → 400 ± 100. Walker: td3 50, 51 → 50.5 ± 0.5
    assert header == ["algorithm", "Hopper-v5", "Walker2d-v5", "average rank"]
    assert rows == [["td3", "150.0 ± 50.0 (2)", "50.5 ± 0.5 (1)", "1.50"], ["serl_os_ef", "400.0 ± 100.0 (1)", "40.0 ± 0.0 (2)", "1.50"]]
    assert {(r["env"], r["algorithm"]): r["finals"] for r in recs}[("Hopper-v5", "serl_os_ef")] == "300.000;500.000"
    _, arows, _ = antmaze_table(g, ["AntMaze_UMaze-v5"])
    assert arows == [["serl_os_ef", "0.40 (0.60, 0.40)"]]  # mean 0.4, max 0.6, median 0.4
    _, trows, trecs = timing_table(g)
    t = {(r["env"], r["algorithm"]): r for r in trecs}
    # 40 s for 2000 frames: 200 s per 10k frames, 50 frames/s; updates 2 × 100 over 2 × 1 s of train = 100/s
    assert t[("Hopper-v5", "serl_os_ef")]["s_per_10k_frames"] == 200.0 and t[("Hopper-v5", "serl_os_ef")]["frames_per_s"] == 50.0
    assert t[("Hopper-v5", "serl_os_ef")]["updates_per_s_train"] == 100.0
    # 200 updates over 2000 frames: 0.1 per frame; 40 s for 200 updates: 200 s per 1,000
    assert t[("Hopper-v5", "serl_os_ef")]["updates_per_frame"] == 0.1 and t[("Hopper-v5", "serl_os_ef")]["s_per_1k_updates"] == 200.0
    assert t[("Hopper-v5", "serl_os_ef")]["share_train"] == 25.0 and t[("Hopper-v5", "serl_os_ef")]["share_evaluate"] == 75.0
    said = write_report(out, out / "report")
    assert "10 finished runs" in said[0]
    for f in ("scores.md", "scores.csv", "antmaze.md", "timing.md", "report.md", "curves_Hopper-v5.png",
              "diag_Hopper-v5_serl_os_ef.png", "curves_AntMaze_UMaze-v5.png"):
        assert (out / "report" / f).stat().st_size > 0, f
    assert "400.0 ± 100.0 (1)" in (out / "report" / "scores.md").read_text()


def test_diagnostics_table_by_hand(tmp_path):
    out = tmp_path / "suite"
    # two serl_os_ef seeds: 3 of 4 trajectories kept each generation (75 %); sub1 always OPM (GO 0 %), sub2 GO
    # every second generation (50 %); the RL actor's own tests end at 30 and 50 (40 ± 10); td3's own is its test
    for seed, rl in enumerate((30.0, 50.0)):
        _fake_run(out, "Hopper-v5", "serl_os_ef", seed, [(1000, 1.0), (2000, 2.0), (3000, 3.0), (4000, 4.0)], wall=4.0)
        d = out / "runs" / "Hopper-v5" / "serl_os_ef" / f"seed{seed}" / "metrics.csv"
        rows = list(csv.DictReader(open(d)))
        for i, r in enumerate(rows):
            r.update(rl_test_score=rl if i == 3 else 0.0, synced=seed, div_actions=0.5, rl_gap_actions=0.25)
        with open(d, "w", newline="") as f:
            w = csv.DictWriter(f, list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        _fake_run(out, "Hopper-v5", "td3", seed, [(1000, 5.0), (2000, 7.0 + seed)], wall=2.0)
    header, rows, recs = diagnostics_table(groups(collect(out)[0]))
    r = {x["algorithm"]: x for x in recs}
    assert (r["serl_os_ef"]["rl_final_mean"], r["serl_os_ef"]["rl_final_std"]) == (40.0, 10.0)
    assert (r["serl_os_ef"]["filter_kept_pct"], r["serl_os_ef"]["go_sub1_pct"], r["serl_os_ef"]["go_sub2_pct"]) == ("75.0", "0.0", "50.0")
    assert r["serl_os_ef"]["synced_pct"] == "50.0"  # seed 0 never, seed 1 always
    assert (r["serl_os_ef"]["div_actions_first"], r["serl_os_ef"]["rl_gap_last"]) == (0.5, 0.25)
    assert (r["td3"]["rl_final_mean"], r["td3"]["rl_final_std"]) == (7.5, 0.5)  # td3's champion is its actor
    write_report(out, out / "report")
    for f in ("diagnostics.md", "rl_curves_Hopper-v5.png", "diag_Hopper-v5_serl_os_ef.png"):
        assert (out / "report" / f).stat().st_size > 0, f


def test_curve_on_grid_holds_each_test_score_until_the_next():
    class R:
        def __init__(self, curve):
            self.curve = curve

    # run 1 tests at 0, 10 (scores 0, 10); run 2 at 0, 5, 10 (0, 20, 30); grid 0, 5, 10 (3 points)
    x, m, s = curve_on_grid([R([(0, 0.0), (10, 10.0)]), R([(0, 0.0), (5, 20.0), (10, 30.0)])], points=3)
    assert x.tolist() == [0, 5, 10]
    assert m.tolist() == [0.0, 10.0, 20.0]  # at 5: run 1 still holds 0, run 2 has 20
    assert np.allclose(s, [0.0, 10.0, 10.0])


def test_runs_in_parallel_skip_what_is_done_and_resume_what_stopped(tmp_path):
    """Two tiny runs two at a time; the same command again starts nothing; a run stopped after 2 generations
    (with its checkpoint) continues from it instead of starting over."""
    out = tmp_path / "s"
    specs = plan(["Hopper-v5"], ["td3", "serl_os_ef"], [0], 600, TINY_SETS, [])
    lines: list[str] = []
    assert execute(specs, out, jobs=2, every=0.5, say=lines.append) == 0
    assert "2 to run, 2 at a time" in lines[0]
    for s in specs:
        assert json.loads((s.path(out) / STATE_FILE).read_text())["status"] == "done"
        assert int(list(csv.DictReader(open(s.path(out) / "metrics.csv")))[-1]["frames"]) >= 600
    stamp = {s: (s.path(out) / "metrics.csv").stat().st_mtime_ns for s in specs}
    lines.clear()
    assert execute(specs, out, jobs=2, say=lines.append) == 0
    assert "2 already done, 0 to run" in lines[0]
    assert all((s.path(out) / "metrics.csv").stat().st_mtime_ns == stamp[s] for s in specs)

    # a larger --frames continues the finished runs from their checkpoints to the new budget
    before = {s: list(csv.DictReader(open(s.path(out) / "metrics.csv"))) for s in specs}
    bigger = plan(["Hopper-v5"], ["td3", "serl_os_ef"], [0], 900, TINY_SETS, [])
    lines.clear()
    assert execute(bigger, out, jobs=2, say=lines.append) == 0
    assert "0 already done, 2 to run" in lines[0]
    for s, b in zip(specs, bigger):
        rows = list(csv.DictReader(open(b.path(out) / "metrics.csv")))
        assert rows[:len(before[s])] == before[s] and int(rows[-1]["frames"]) >= 900
        assert json.loads((b.path(out) / STATE_FILE).read_text())["frames"] == 900

    # a stopped run: serl-train made 2 generations (and a checkpoint), then the suite is asked again
    from serl_ros.train import main as train_main

    s = Spec("Hopper-v5", "serl_os_ef", 1, 600, tuple(x.split("=", 1) for x in TINY_SETS))
    d = s.path(out)
    assert train_main(s.train_args(1) + ["--run-dir", str(d), "--generations", "2", "--quiet"]) == 0
    (d / STATE_FILE).write_text(json.dumps({"status": "stopped"}))
    first = list(csv.DictReader(open(d / "metrics.csv")))
    assert len(first) == 2
    assert execute([s], out, jobs=1, say=lines.append) == 0
    rows = list(csv.DictReader(open(d / "metrics.csv")))
    assert rows[:2] == first and len(rows) > 2 and int(rows[-1]["frames"]) >= 600
    assert "resumed" in Path(json.loads((d / STATE_FILE).read_text())["log"]).read_text()


def test_memg_runs_give_a_table_xi(tmp_path, monkeypatch):
    """A tiny MEMG suite (synthetic profile): the report's Table XI row is the evaluation of the run's champion."""
    from serl_ros.memg_eval import _load_run, evaluate

    monkeypatch.delenv("SERL_ROS_MEMG_CSV", raising=False)
    out = tmp_path / "m"
    specs = plan(["serl_ros/MEMG-v0"], ["td3"], [0], 240, ["learning_starts=48", "hidden_sizes=[16, 16]", "batch_size=16",
                                                          "test_every=240", "test_episodes=1"], [])
    assert execute(specs, out, jobs=1, say=lambda _: None) == 0
    said = write_report(out, out / "report", "synthetic")
    assert any("Table XI on synthetic" in x for x in said)
    expected = evaluate(_load_run(str(specs[0].path(out)))[0], "synthetic")
    rows = list(csv.DictReader(open(out / "report" / "memg.csv")))
    assert len(rows) == 1 and rows[0]["algorithm"] == "td3" and rows[0]["profile"] == "synthetic"
    assert float(rows[0]["cost_k_mean"]) == round(expected.cost_k, 3)
    assert float(rows[0]["emission_t_mean"]) == round(expected.emission, 3)
    assert "synthetic year" in (out / "report" / "memg.md").read_text()


def test_a_slow_starting_run_still_gets_its_state(tmp_path, monkeypatch):
    """On a loaded machine serl-train may make its directory later than the suite waits at the start: the
    state (what was asked, and done) is written anyway, so the run counts as done and the report reads it."""
    import serl_ros.suite as suite

    monkeypatch.setattr(suite, "START_WAIT", 0.0)
    out = tmp_path / "slow"
    specs = plan(["Hopper-v5"], ["td3"], [0], 600, TINY_SETS, [])
    assert execute(specs, out, jobs=1, say=lambda _: None) == 0
    st = json.loads((specs[0].path(out) / STATE_FILE).read_text())
    assert (st["env"], st["variant"], st["seed"], st["frames"], st["status"]) == ("Hopper-v5", "td3", 0, 600, "done")
    lines: list[str] = []
    assert execute(specs, out, jobs=1, say=lines.append) == 0
    assert "1 already done, 0 to run" in lines[0]

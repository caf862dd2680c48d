"""`serl-suite`: benchmark runs (variants × environments × seeds) and the paper's tables and plots from them.

    serl-suite run OUT --envs Hopper-v5 HalfCheetah-v5 --variants td3 erl_os serl_os_ef --seeds 0 1 2 \\
                       --frames 20000 --set learning_starts=2000
    serl-suite run OUT --envs Hopper-v5 --variants serl_os_ef --grid k=0.1,0.4 --grid beta=0.1,0.5 --seeds 0 1 2
    serl-suite report OUT                      # OUT/report/: tables (.md, .csv) and plots (.png)

`run` executes every run as its own `serl-train` process, up to `--jobs` at a time (default: the cores),
each a normal run directory under OUT/runs/<env>/<label>/seed<k>/. It is resumable: a run that finished is
not redone, an interrupted one continues from its checkpoint, so the same command can be given again after
a Ctrl-C or a crash. Progress and an ETA (from the frames done so far) are printed every `--every` seconds.
A `--grid NAME=V1,V2` axis runs the chosen variants once per value (one axis at a time, the others at their
defaults: an ablation), labelled `<variant> NAME=V`.

`report` reads every run directory under OUT (their config.yaml and metrics.csv; nothing is unpickled) and
writes Table V–VIII style final scores (Mean ± Std (rank), average rank), Table X style for Ant-Maze
(Mean (Maximum, Median)), Table IX style seconds per 10,000 frames and a throughput table by phase, the
learning curves (mean ± std over seeds) per environment, and the paper's diagnostics per group: the return
of every individual over generations, the share of population trajectories the filter rejected, the operator
each subpopulation received, and the RL agent's return beside the population's.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .core.config import VARIANTS, ConfigError, load_config, parse_set

START_WAIT = 5.0  # seconds `_start` waits for serl-train to make the run directory (then the poll loop takes over)
STATE_FILE = "suite.json"  # in each run directory: what the suite asked for and whether it finished


# ------------------------------------------------------------------ the plan
@dataclass(frozen=True)
class Spec:
    """One run of the plan."""

    env: str
    variant: str
    seed: int
    frames: int
    sets: tuple[tuple[str, str], ...] = ()  # common --set overrides
    axis: tuple[str, str] | None = None  # the ablation value of this run, if any

    @property
    def label(self) -> str:
        return self.variant + (f" {self.axis[0]}={self.axis[1]}" if self.axis else "")

    def path(self, out: Path) -> Path:
        tag = self.variant + (f"__{self.axis[0]}={self.axis[1]}" if self.axis else "")
        return out / "runs" / self.env / tag / f"seed{self.seed}"

    def train_args(self, threads: int | None) -> list[str]:
        sets = dict(self.sets)
        sets.update(env_id=self.env, variant=self.variant, seed=str(self.seed), total_frames=str(self.frames))
        if self.axis:
            sets[self.axis[0]] = self.axis[1]
        if threads is not None and "torch_threads" not in dict(self.sets):
            sets["torch_threads"] = str(threads)
        return [x for k, v in sets.items() for x in ("--set", f"{k}={v}")]


def plan(envs: list[str], variants: list[str], seeds: list[int], frames: int, sets: list[str], grid: list[str],
         config: str | None = None) -> list[Spec]:
    """Every run, in the order they are started (seeds outermost, so early results cover every group). Each
    run's whole config is validated here (ConfigError names the parameter), not in the 18th subprocess."""
    for v in variants:
        if v not in VARIANTS:
            raise ConfigError(f"--variants: unknown variant {v!r}; one of {', '.join(VARIANTS)}")
    if frames <= 0:
        raise ConfigError("--frames must be > 0")
    common = tuple(parse_set(sets).items())  # NAME=VALUE strings; the whole config is checked below
    axes: list[tuple[str, str] | None] = []
    for g in grid:
        name, sep, values = g.partition("=")
        if not sep or not values:
            raise ConfigError(f"--grid {g!r}: write NAME=V1,V2,...")
        for v in values.split(","):
            axes.append((name, v))
    if not axes:
        axes = [None]
    specs = [Spec(e, v, s, frames, common, a) for s in seeds for e in envs for a in axes for v in variants]
    checked = set()
    for sp in specs:
        overrides = dict(x.split("=", 1) for x in sp.train_args(None)[1::2])
        key = tuple(sorted((k, v) for k, v in overrides.items() if k != "seed"))
        if key not in checked:
            checked.add(key)
            load_config(config, overrides)
    return specs


def run_state(path: Path) -> dict:
    try:
        return json.loads((path / STATE_FILE).read_text())
    except (OSError, ValueError):
        return {}


def frames_done(path: Path) -> int:
    """The frames of the last generation in a run's metrics.csv (0 if none yet)."""
    try:
        with open(path / "metrics.csv", newline="") as f:
            last = None
            for last in csv.DictReader(f):
                pass
        return int(last["frames"]) if last else 0
    except (OSError, KeyError, ValueError, TypeError):
        return 0


# ------------------------------------------------------------------ running
@dataclass
class Running:
    spec: Spec
    proc: subprocess.Popen
    started: float
    frames0: int
    log: object = field(repr=False)
    log_path: str = ""
    state_written: bool = False  # the run's suite.json (written once serl-train has made the directory)

    def write_state(self, out: Path) -> None:
        """suite.json as the run starts: what the suite asked for (under load serl-train may take longer to
        make the directory than `_start` waits: then the poll loop writes it)."""
        path = self.spec.path(out)
        if self.state_written or not path.is_dir():
            return
        s = self.spec
        state = {**run_state(path), **_asked(s), "status": "running", "log": self.log_path}  # (a resumed run keeps its seconds)
        (path / STATE_FILE).write_text(json.dumps(state, indent=1))
        self.state_written = True


def _asked(s: Spec) -> dict:
    return {"env": s.env, "variant": s.variant, "label": s.label, "seed": s.seed, "frames": s.frames,
            "axis": list(s.axis) if s.axis else None}


def execute(specs: list[Spec], out: Path, jobs: int, every: float = 30.0, config: str | None = None,
            say=print) -> int:
    """Run what is not finished yet, `jobs` at a time. Returns the number of runs that failed."""
    out.mkdir(parents=True, exist_ok=True)
    todo = [s for s in specs if not _finished(s, out)]
    total_frames = sum(s.frames for s in specs)
    done_frames = base = sum(s.frames for s in specs if s not in todo)
    say(f"serl-suite: {len(specs)} runs, {len(specs) - len(todo)} already done, {len(todo)} to run, {jobs} at a time -> {out}")
    threads = 1 if jobs > 1 else None  # parallel runs: one torch thread each (two threads each fight for the cores)
    running: list[Running] = []
    failed: list[Spec] = []
    t0, last_say = time.monotonic(), time.monotonic()
    stop = {"asked": False}

    def on_signal(signum, frame):
        if stop["asked"]:
            raise KeyboardInterrupt
        stop["asked"] = True
        say("serl-suite: stopping: running runs checkpoint and stop; give the same command again to continue")
        for r in running:
            r.proc.send_signal(signal.SIGINT)

    old = signal.signal(signal.SIGINT, on_signal)
    try:
        while todo or running:
            while todo and len(running) < jobs and not stop["asked"]:
                s = todo.pop(0)
                running.append(_start(s, out, threads, config))
                base += running[-1].frames0
            for r in list(running):
                rc = r.proc.poll()
                r.write_state(out)
                if rc is None:
                    continue
                running.remove(r)
                r.log.close()
                path = r.spec.path(out)
                state = {**_asked(r.spec), "log": r.log_path, **run_state(path)}
                if rc == 0:
                    state.update(status="done", seconds=state.get("seconds", 0.0) + time.monotonic() - r.started)
                    done_frames += r.spec.frames
                    say(f"serl-suite: done   {_name(r.spec)} in {time.monotonic() - r.started:.0f} s")
                else:
                    state.update(status="stopped" if stop["asked"] else "failed", returncode=rc)
                    if not stop["asked"]:
                        failed.append(r.spec)
                        say(f"serl-suite: FAILED {_name(r.spec)} (exit {rc}); its output: {path / 'suite.log'}")
                (path / STATE_FILE).write_text(json.dumps(state, indent=1))
            if stop["asked"] and not running:
                break
            if time.monotonic() - last_say >= every and running:
                last_say = time.monotonic()
                say(progress(running, done_frames, base, total_frames, t0, out, len(specs) - len(todo) - len(running)))
            time.sleep(0.2)
    finally:
        signal.signal(signal.SIGINT, old)
        for r in running:  # a second Ctrl-C: do not leave runs behind
            r.proc.kill()
    say(f"serl-suite: {'stopped' if stop['asked'] else 'finished'} after {time.monotonic() - t0:.0f} s; "
        f"{len(failed)} failed" + (": " + ", ".join(_name(s) for s in failed) if failed else ""))
    return len(failed) + (1 if stop["asked"] else 0)


def _finished(s: Spec, out: Path) -> bool:
    """Done at this budget (a run done at a smaller --frames is continued to the new one)."""
    st = run_state(s.path(out))
    return st.get("status") == "done" and int(st.get("frames", 0)) >= s.frames


def _name(s: Spec) -> str:
    return f"{s.env} {s.label} seed {s.seed}"


def _start(s: Spec, out: Path, threads: int | None, config: str | None) -> Running:
    path = s.path(out)
    resume = (path / "checkpoint.pt").is_file() and (path / "metrics.csv").is_file()
    if resume:
        args = ["--resume", str(path), "--set", f"total_frames={s.frames}"]  # the same, or a larger budget
    else:
        if path.exists():  # started but never checkpointed: start again
            for f in sorted(path.rglob("*"), reverse=True):
                f.unlink() if f.is_file() else f.rmdir()
            path.rmdir()
        args = (["--config", config] if config else []) + s.train_args(threads) + ["--run-dir", str(path)]
        path.parent.mkdir(parents=True, exist_ok=True)
    env = {**os.environ}
    if threads == 1:
        env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    log_path = path.parent / f"{path.name}.suite.log"
    log = open(log_path, "a")
    proc = subprocess.Popen([sys.executable, "-m", "serl_ros.train", *args, "--quiet"], stdout=log, stderr=subprocess.STDOUT,
                            env=env, start_new_session=True)
    # the state file is written once serl-train has made the directory
    deadline = time.monotonic() + START_WAIT
    while time.monotonic() < deadline and not path.is_dir() and proc.poll() is None:
        time.sleep(0.05)
    r = Running(s, proc, time.monotonic(), frames_done(path) if resume else 0, log, str(log_path))
    r.write_state(out)
    return r


def progress(running: list[Running], done_frames: int, base: int, total_frames: int, t0: float, out: Path, finished: int) -> str:
    """One progress line. `base`: frames that were already done before this session (not part of its rate)."""
    now_frames = [frames_done(r.spec.path(out)) for r in running]
    gained = done_frames + sum(now_frames)
    elapsed = time.monotonic() - t0
    rate = (gained - base) / elapsed if elapsed > 0 else 0.0
    eta = (total_frames - gained) / rate if rate > 0 else float("nan")
    parts = ", ".join(f"{r.spec.env} {r.spec.label} s{r.spec.seed} {100 * f / r.spec.frames:.0f}%" for f, r in zip(now_frames, running))
    return (f"serl-suite: {finished} done, running [{parts}] | frames {gained:,}/{total_frames:,} "
            f"({100 * gained / total_frames:.1f}%) | {elapsed / 60:.1f} min, {rate:.0f} frames/s | ETA {_duration(eta)}")


def _duration(s: float) -> str:
    if s != s or math.isinf(s):
        return "-"
    return f"{s / 60:.0f} min" if s >= 90 else f"{s:.0f} s"


# ------------------------------------------------------------------ command line
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="serl-suite", description="Benchmark runs and the paper's tables and plots from them.")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run variants x environments x seeds (resumable)")
    r.add_argument("out", help="suite directory (runs go to OUT/runs/)")
    r.add_argument("--envs", nargs="+", default=["Hopper-v5"], help="environment ids")
    r.add_argument("--variants", nargs="+", default=["td3", "erl_os", "serl_os_ef"], help="one or more of " + ", ".join(VARIANTS))
    r.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    r.add_argument("--frames", type=int, default=20000, help="frames budget of every run")
    r.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a parameter in every run")
    r.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2", help="ablation axis (repeatable)")
    r.add_argument("--config", help="parameters YAML under the --set overrides (default: serl-train's)")
    r.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="runs at a time (default: the cores)")
    r.add_argument("--every", type=float, default=30.0, help="seconds between progress lines")
    g = sub.add_parser("report", help="tables and plots from the runs under OUT")
    g.add_argument("out", help="suite directory")
    g.add_argument("--to", help="where to write (default OUT/report)")
    g.add_argument("--memg-profile", help="MEMG profile CSV for Table XI (default: $SERL_ROS_MEMG_CSV)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    out = Path(args.out)
    if args.cmd == "run":
        try:
            if args.jobs < 1:
                raise ConfigError("--jobs must be >= 1")
            if args.config and not Path(args.config).is_file():
                raise ConfigError(f"--config {args.config}: no such file")
            specs = plan(args.envs, args.variants, args.seeds, args.frames, args.set, args.grid, args.config)
        except ConfigError as e:
            print(f"serl-suite: error: {e}", file=sys.stderr)
            return 2
        return 1 if execute(specs, out, args.jobs, args.every, args.config) else 0
    from .report import write_report

    if not (out / "runs").is_dir():
        print(f"serl-suite: error: no runs under {out} (make them with `serl-suite run {out} ...`)", file=sys.stderr)
        return 2
    for line in write_report(out, Path(args.to) if args.to else out / "report", args.memg_profile):
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

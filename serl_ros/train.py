"""`serl-train`: SERL-OS-EF (or any variant) in one process, writing a run directory.

    serl-train                                   # the embedded default config (config/default.yaml)
    serl-train --config config/hopper.yaml --set seed=1 --run-dir runs/hopper-s1
    serl-train --resume runs/hopper-s1           # continue from its checkpoint
    python -m serl_ros.train --list-params

Bad parameters are refused before anything runs (exit status 2).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from .core.config import FIELDS, VARIANTS, ConfigError, load_config, param_help, param_type, parse_set


def default_config_path() -> Path:
    """config/default.yaml: from the installed share directory, else from the source tree."""
    try:
        from ament_index_python.packages import get_package_share_directory

        p = Path(get_package_share_directory("serl_ros")) / "config" / "default.yaml"
        if p.is_file():
            return p
    except Exception:  # no ament index (not built or not sourced): run from the source tree
        pass
    return Path(__file__).resolve().parents[1] / "config" / "default.yaml"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="serl-train",
        description="Train SERL-OS-EF or one of its variants (" + ", ".join(VARIANTS) + ") in one process.",
    )
    p.add_argument("--config", help="ROS 2 parameters YAML (default: the packaged config/default.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override one parameter (repeatable)")
    p.add_argument("--run-dir", help="run directory to create (default: runs/<variant>-<env>-s<seed>-<time>)")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its checkpoint (only total_frames may be --set)")
    p.add_argument("--generations", type=int, help="stop after this many generations (checkpointed; continue with --resume)")
    p.add_argument("--list-params", action="store_true", help="print every parameter with its default and range")
    p.add_argument("--quiet", action="store_true", help="no per-generation progress lines")
    return p


def _list_params() -> None:
    from .core.config import SYSTEM, raw_defaults, system_help

    defaults = raw_defaults()
    for name in FIELDS:
        print(f"{name:24s} {param_type(name).__name__:5s} default={defaults[name]!r:14s} {param_help(name)}")
    print("\nnode system (every ROS node declares these; serl-train checks and ignores them):")
    for name, sp in SYSTEM.items():
        print(f"{name:24s} {type(sp.default).__name__:5s} default={sp.default!r:14s} {system_help(name)}")


def progress_line(st, cfg, t0: float, frames0: int) -> str:
    """One line per generation, shared by serl-train and the coordinator."""
    pct = 100.0 * st.frames / cfg.total_frames
    elapsed = time.perf_counter() - t0
    rate = (st.frames - frames0) / elapsed if elapsed > 0 else 0.0
    eta = max(cfg.total_frames - st.frames, 0) / rate if rate > 0 else float("nan")

    def f(x: float) -> str:
        return "-" if x != x else f"{x:.1f}"

    parts = [
        f"gen {st.generation:4d}",
        f"frames {st.frames:>8,d}/{cfg.total_frames:,d} ({pct:5.1f}%)",
    ]
    if st.filter_total:
        parts.append(f"fitness best/mean/worst {f(st.fitness_best)}/{f(st.fitness_mean)}/{f(st.fitness_worst)}")
    parts.append(f"rl {f(st.rl_fitness)}")
    if st.test_score == st.test_score:
        parts.append(f"TEST {st.test_score:.1f}")
    if st.filter_total:
        parts.append(f"filter {st.filter_accepted}/{st.filter_total}")
        parts.append(f"ops {st.operator_sub1}/{st.operator_sub2}")
        parts.append("synced" if st.synced else "")
    parts.append(f"m {st.m:.3f} upd {st.updates}")
    parts.append(f"{elapsed:6.0f}s ETA {eta:5.0f}s" if eta == eta else f"{elapsed:6.0f}s")
    return " | ".join(p for p in parts if p)


def _check_device(name: str) -> None:
    from .core.learner import resolve_device

    try:
        resolve_device(name)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.list_params:
        _list_params()
        return 0
    from .core.kernel import choice as kernel_choice
    from .rundir import CheckpointClock, RunDir, RunDirError, default_run_dir  # torch: only once the arguments parsed

    try:
        if args.generations is not None and args.generations < 1:
            raise ConfigError("--generations must be >= 1")
        overrides = parse_set(args.set)
        kernel_choice()  # SERL_ROS_TD3_KERNEL, checked before a run directory is made or loaded
        if args.resume:
            if args.config:
                raise ConfigError("--resume takes its config from the run directory; drop --config")
            extra = set(overrides) - {"total_frames"}
            if extra:
                raise ConfigError(f"--resume allows only --set total_frames=...; not {', '.join(sorted(extra))}")
            run = RunDir(args.resume)
            cfg, state = run.resume()
            for note in run.notes:
                print(f"serl-train: {note}", file=sys.stderr)
            if overrides:
                cfg = cfg.replace(total_frames=overrides["total_frames"])
        else:
            cfg, _system = load_config(args.config or default_config_path(), overrides)
            _check_device(cfg.device)
            run = RunDir(args.run_dir or default_run_dir(cfg))
            state = None
            run.create(cfg)
    except (ConfigError, RunDirError) as e:
        print(f"serl-train: error: {e}", file=sys.stderr)
        return 2

    from .core.loop import Trainer  # heavy imports after the arguments are known to be good

    trainer = Trainer(cfg)
    if state is not None:
        trainer.load_state_dict(state)
        print(f"serl-train: resumed {run.path} at generation {trainer.generation}, {trainer.frames:,} frames", flush=True)
    else:
        print(f"serl-train: {cfg.variant} on {cfg.env_id}, seed {cfg.seed}, {cfg.total_frames:,} frames -> {run.path}", flush=True)
    title = f"{cfg.variant} on {cfg.env_id} (seed {cfg.seed})"
    t0, frames0 = time.perf_counter(), trainer.frames
    clock = CheckpointClock(cfg)
    unsaved = {"error": "", "generation": trainer.generation if state is not None else -1}

    def save() -> bool:
        """A checkpoint of the generation just finished; a failure (a full disk, say) is tried again after
        every generation until one works."""
        try:
            run.save_checkpoint(cfg, trainer.state_dict())
        except RunDirError as e:
            unsaved["error"] = str(e)
            print(f"serl-train: {e}; trying again after the next generation", file=sys.stderr, flush=True)
            return False
        unsaved.update(error="", generation=trainer.generation)
        clock.saved()
        return True

    recorder = None
    if cfg.record:
        from .bag import TrainRecorder

        recorder = TrainRecorder(run.path, trainer.generation + 1)

    def on_generation(st) -> None:
        run.append_metrics(st.row())
        if recorder is not None:
            recorder.generation(cfg, st, trainer)
        if clock.due(st.generation, trainer.done) or unsaved["error"]:
            save()
        if st.test_score == st.test_score or trainer.done:
            run.plot(title)
        if not args.quiet:
            print(progress_line(st, cfg, t0, frames0), flush=True)

    # A first Ctrl-C (or SIGTERM) finishes the generation, checkpoints and exits; a second one aborts at once.
    stop = {"asked": False}

    def on_signal(signum, frame):
        if stop["asked"]:
            raise KeyboardInterrupt
        stop["asked"] = True
        print(f"\nserl-train: stopping after generation {trainer.generation + 1} to write a checkpoint "
              "(Ctrl-C again to abort without one)", file=sys.stderr, flush=True)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        trainer.run(max_generations=args.generations, on_generation=on_generation, should_stop=lambda: stop["asked"])
    except KeyboardInterrupt:
        print(f"\nserl-train: aborted; the last checkpoint is in {run.checkpoint_file} "
              f"(continue with: serl-train --resume {run.path})", file=sys.stderr)
        return 130
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if recorder is not None:
            recorder.close()
    if unsaved["error"] or (not trainer.done and unsaved["generation"] != trainer.generation):
        if not save():
            print(f"serl-train: failed: the last checkpoint could not be written ({unsaved['error']}); the newest one on "
                  f"disk is older (continue with --resume {run.path} once the cause is fixed)", file=sys.stderr)
            return 1
    if not trainer.done:
        run.plot(title)
        why = "stopped" if stop["asked"] else "paused"
        print(f"serl-train: {why} after generation {trainer.generation}; continue with: serl-train --resume {run.path}")
        return 130 if stop["asked"] else 0
    print(f"serl-train: done in {trainer.wall_s:.0f}s: final test score {trainer.last_test_score:.1f}; "
          f"{run.metrics_file}, {run.plot_file}, {run.checkpoint_file}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

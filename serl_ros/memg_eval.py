"""serl-memg-eval: Table XI's figures for a policy on the MEMG task — total cost and carbon emission over
all test days, mean ± std over seeds (rules) or run directories (learned policies).

    serl-memg-eval --rule off random chp_max --seeds 0 1 2
    serl-memg-eval --policy runs/memg-s0 runs/memg-s1 runs/memg-s2 --profile my_year.csv --csv table.csv
    serl-memg-eval --policy runs/td3-s0 runs/td3-s1 --policy runs/serl-s0 runs/serl-s1   # two lines

Each ``--policy`` group is one line: the champion of each run directory's checkpoint.pt (any variant),
run noiselessly over every test day in calendar order. The rules:

* ``off``: everything off and PV curtailed (CHP 0, boiler 0, storages idle, PV used 0);
* ``random``: uniform random actions in [-1, 1]^5, drawn from ``numpy.random.default_rng(seed)``;
* ``chp_max``: CHP at maximum, boiler off, all PV used, storages idle.

The profile is ``--profile CSV``, else ``$SERL_ROS_MEMG_CSV``, else the synthetic year — in which case
every line says "(synthetic profile)". The std is the population std (numpy's default, ddof=0) over the
group's members; Table XI does not say which it used.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .core.memg import ENV_ID, PROFILE_ENV_VAR, MEMGEnv, Profile, ProfileError, resolve_profile

RULES: tuple[str, ...] = ("off", "random", "chp_max")
_OFF = np.array([-1.0, -1.0, 0.0, 0.0, -1.0], dtype=np.float32)
_CHP_MAX = np.array([1.0, -1.0, 0.0, 0.0, 1.0], dtype=np.float32)

Policy = Callable[[np.ndarray], np.ndarray]


def rule_policy(name: str, seed: int = 0) -> Policy:
    """The rule-based baseline ``name`` (one of :data:`RULES`) as an obs → action callable."""
    if name == "off":
        return lambda obs: _OFF
    if name == "chp_max":
        return lambda obs: _CHP_MAX
    if name == "random":
        rng = np.random.default_rng(seed)
        return lambda obs: rng.uniform(-1.0, 1.0, size=5).astype(np.float32)
    raise ValueError(f"unknown rule {name!r}; rules: {', '.join(RULES)}")


@dataclass
class EvalResult:
    """Totals over the test days: cost in $ and emission in t, plus per-day values (calendar order)."""

    cost: float
    emission: float
    day_cost: np.ndarray
    day_emission: np.ndarray

    @property
    def cost_k(self) -> float:
        return self.cost / 1000.0


def evaluate(policy: Policy, profile: Profile | str | None = None) -> EvalResult:
    """Runs ``policy`` over every test day of ``profile`` (see ``resolve_profile``) and sums cost and emission."""
    env = MEMGEnv(profile, mode="test")
    n = len(env.days)
    day_cost = np.zeros(n)
    day_em = np.zeros(n)
    for k in range(n):
        obs, _ = env.reset(options={"day": k})
        c = e = 0.0
        while True:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            c += info["cost"]
            e += info["emission"]
            if terminated or truncated:
                break
        day_cost[k], day_em[k] = c, e
    return EvalResult(float(day_cost.sum()), float(day_em.sum()), day_cost, day_em)


def _load_run(run_dir: str) -> tuple[Policy, str]:
    from .rundir import RunDir, RunDirError

    try:
        policy, cfg = RunDir(run_dir).load_champion()
    except RunDirError as e:
        raise SystemExit(f"serl-memg-eval: {e}") from None
    if cfg.env_id != ENV_ID:
        raise SystemExit(f"serl-memg-eval: run '{run_dir}' was trained on {cfg.env_id!r}, not {ENV_ID}")
    in_dim = policy.layers[0][0].shape[1]
    out_dim = policy.layers[-1][0].shape[0]
    if (in_dim, out_dim) != (7, 5):
        raise SystemExit(f"serl-memg-eval: run '{run_dir}' has a {in_dim}->{out_dim} policy; MEMG needs 7->5")
    return policy, cfg.variant


@dataclass
class Row:
    label: str
    members: list[str]
    results: list[EvalResult]

    def stats(self) -> tuple[float, float, float, float]:
        c = np.array([r.cost_k for r in self.results])
        e = np.array([r.emission for r in self.results])
        return float(c.mean()), float(c.std()), float(e.mean()), float(e.std())


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="serl-memg-eval",
        description="Table XI of the MEMG task: total cost (thousand $) and carbon emission (t) over all "
        "test days, mean ± std over seeds or run directories.",
    )
    p.add_argument("--policy", nargs="+", action="append", metavar="RUN_DIR", default=[],
                   help="run directories (checkpoint.pt) evaluated as one group; repeat for more groups")
    p.add_argument("--rule", nargs="+", choices=RULES, default=[], help="rule-based baselines to evaluate")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="seeds of the rules (default: 0 1 2)")
    p.add_argument("--profile", default=None,
                   help=f"profile CSV (date,hour,GC,GG,Heat); default ${PROFILE_ENV_VAR}, else the synthetic year; "
                   "'synthetic' forces the synthetic year")
    p.add_argument("--csv", default=None, metavar="OUT", help="also write the numbers to this CSV file")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if not args.policy and not args.rule:
        _parser().error("give --policy RUN_DIR ... and/or --rule off|random|chp_max")
    try:
        profile = resolve_profile(args.profile)
    except ProfileError as e:
        print(f"serl-memg-eval: {e}", file=sys.stderr)
        return 2
    tag = " (synthetic profile)" if profile.synthetic else ""
    rows: list[Row] = []
    for group in args.policy:
        loaded = [_load_run(d) for d in group]
        variants = sorted({v for _, v in loaded})
        rows.append(Row(f"{'/'.join(variants)} ({len(group)} run{'s' if len(group) > 1 else ''})", list(group),
                        [evaluate(pol, profile) for pol, _ in loaded]))
    for rule in args.rule:
        rows.append(Row(f"rule {rule}", [f"seed {s}" for s in args.seeds],
                        [evaluate(rule_policy(rule, s), profile) for s in args.seeds]))

    n_days = len(profile.test_days)
    print(f"MEMG test days: {n_days}; profile: {profile.label}")
    width = max(len(r.label) for r in rows)
    print(f"{'policy':<{width}}  {'cost (thous.$)':>20}  {'carbon emission (t)':>22}")
    for r in rows:
        cm, cs, em, es = r.stats()
        print(f"{r.label:<{width}}  {cm:>10.2f} ± {cs:<7.2f}  {em:>11.2f} ± {es:<8.2f}{tag}")
    if args.csv:
        out = Path(args.csv)
        with out.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["policy", "member", "cost_thousand_usd", "emission_t", "test_days", "profile", "synthetic"])
            for r in rows:
                for m, res in zip(r.members, r.results):
                    w.writerow([r.label, m, f"{res.cost_k:.6f}", f"{res.emission:.6f}", n_days, profile.source, profile.synthetic])
                cm, cs, em, es = r.stats()
                w.writerow([r.label, "mean", f"{cm:.6f}", f"{em:.6f}", n_days, profile.source, profile.synthetic])
                w.writerow([r.label, "std", f"{cs:.6f}", f"{es:.6f}", n_days, profile.source, profile.synthetic])
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

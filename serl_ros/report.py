"""`serl-suite report`: the paper's tables and plots from a suite's run directories (see serl_ros.suite).

Reads only text: each run's suite.json, config.yaml and metrics.csv (and, for Table XI, the champion from
checkpoint.pt through `torch.load(weights_only=True)`). Writes to the report folder:

- scores.md / scores.csv       Table V–VIII style: final test score Mean ± Std (rank) per environment and the
                               average rank (Ant-Maze environments go to antmaze.*, Table X style)
- antmaze.md / antmaze.csv     Table X style: Mean (Maximum, Median) of the final test score
- memg.md / memg.csv           Table XI style: total cost (k$) and emission (t) on the 125 test days
- timing.md / timing.csv       Table IX style: seconds per 10,000 frames, and frames/s, updates/s and the
                               share of wall-clock of every phase
- curves_<env>.png             test score against frames, mean ± std over seeds, one line per variant
- rl_curves_<env>.png          the RL actor's own test score against frames (td3: the agent alone)
- diagnostics.md / .csv        per label: the RL actor's final test score, the share the filter kept, GO's share
                               per subpopulation, how often the RL actor was copied in, the population's spread
- diag_<env>_<label>.png       per-individual return, filter rejections, operators, RL vs population, diversity
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .core.metrics import PHASES
from .suite import STATE_FILE

ANTMAZE_PREFIX = "AntMaze"
MEMG_ENV = "serl_ros/MEMG-v0"


@dataclass
class Run:
    path: Path
    env: str
    label: str
    variant: str
    seed: int
    frames_budget: int
    rows: list[dict]
    params: dict

    @property
    def curve(self) -> list[tuple[int, float]]:
        return [(int(r["frames"]), float(r["test_score"])) for r in self.rows if r.get("test_score") not in ("", None)]

    @property
    def final(self) -> float:
        c = self.curve
        return c[-1][1] if c else math.nan

    @property
    def rl_curve(self) -> list[tuple[int, float]]:
        """The RL actor's own test score over frames: `rl_test_score`, or (td3, whose champion is its actor, and
        runs of a serl_ros before that column) `test_score` for td3."""
        col = "rl_test_score" if any(r.get("rl_test_score") not in ("", None) for r in self.rows) else (
            "test_score" if self.variant == "td3" else "")
        return [(int(r["frames"]), float(r[col])) for r in self.rows if col and r.get(col) not in ("", None)]

    def col(self, name: str) -> np.ndarray:
        return np.array([_num(r.get(name)) for r in self.rows])


def _num(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def collect(out: Path) -> tuple[list[Run], list[str]]:
    """Every finished run under out/runs (and a note for each one that is not finished or unreadable)."""
    runs, notes = [], []
    for state_file in sorted((out / "runs").rglob(STATE_FILE)):
        d = state_file.parent
        try:
            st = json.loads(state_file.read_text())
            if st.get("status") != "done":
                notes.append(f"{d}: not finished ({st.get('status')}); left out")
                continue
            with open(d / "metrics.csv", newline="") as f:
                rows = list(csv.DictReader(f))
            params = (yaml.safe_load((d / "config.yaml").read_text()) or {}).get("/**", {}).get("ros__parameters", {})
        except (OSError, ValueError, yaml.YAMLError, AttributeError) as e:
            notes.append(f"{d}: unreadable ({e}); left out")
            continue
        runs.append(Run(d, st["env"], st["label"], st["variant"], int(st["seed"]), int(st["frames"]), rows, params))
    return runs, notes


def groups(runs: list[Run]) -> dict[str, dict[str, list[Run]]]:
    """env → label → runs (sorted by seed)."""
    g: dict[str, dict[str, list[Run]]] = {}
    for r in runs:
        g.setdefault(r.env, {}).setdefault(r.label, []).append(r)
    for labels in g.values():
        for rs in labels.values():
            rs.sort(key=lambda r: r.seed)
    return g


def ranks(means: dict[str, float]) -> dict[str, float]:
    """Rank 1 = highest mean; ties share the average of their ranks; NaN ranks last."""
    order = sorted(means, key=lambda k: (-(means[k]) if means[k] == means[k] else math.inf))
    out: dict[str, float] = {}
    i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and means[order[j + 1]] == means[order[i]]:
            j += 1
        for k in order[i:j + 1]:
            out[k] = (i + j) / 2 + 1
        i = j + 1
    return out


def score_table(g: dict[str, dict[str, list[Run]]], envs: list[str]) -> tuple[list[str], list[list[str]], list[dict]]:
    """Table V–VIII style. Returns the Markdown header, rows, and CSV records."""
    labels = sorted({lab for e in envs for lab in g[e]}, key=_label_order)
    header = ["algorithm"] + envs + ["average rank"]
    recs, rank_of = [], {}
    for e in envs:
        means = {lab: float(np.mean([r.final for r in g[e][lab]])) for lab in g[e]}
        rank_of[e] = ranks(means)
    rows = []
    for lab in labels:
        cells, rs = [lab], []
        for e in envs:
            if lab not in g[e]:
                cells.append("-")
                continue
            f = np.array([r.final for r in g[e][lab]])
            mean, std, rk = float(f.mean()), float(f.std()), rank_of[e][lab]
            rs.append(rk)
            cells.append(f"{mean:.1f} ± {std:.1f} ({rk:g})")
            recs.append({"env": e, "algorithm": lab, "mean": round(mean, 3), "std": round(std, 3), "rank": rk, "seeds": len(f),
                         "frames": g[e][lab][0].frames_budget, "finals": ";".join(f"{x:.3f}" for x in f)})
        cells.append(f"{np.mean(rs):.2f}" if rs else "-")
        rows.append(cells)
    return header, rows, recs


def antmaze_table(g, envs):
    labels = sorted({lab for e in envs for lab in g[e]}, key=_label_order)
    header = ["algorithm"] + [f"{e} Mean (Maximum, Median)" for e in envs]
    rows, recs = [], []
    for lab in labels:
        cells = [lab]
        for e in envs:
            if lab not in g[e]:
                cells.append("-")
                continue
            f = np.array([r.final for r in g[e][lab]])
            cells.append(f"{f.mean():.2f} ({f.max():.2f}, {np.median(f):.2f})")
            recs.append({"env": e, "algorithm": lab, "mean": round(float(f.mean()), 4), "max": round(float(f.max()), 4),
                         "median": round(float(np.median(f)), 4), "seeds": len(f), "frames": g[e][lab][0].frames_budget})
        rows.append(cells)
    return header, rows, recs


def timing_table(g):
    """Table IX style seconds per 10,000 frames (mean ± std over seeds), with rates and phase shares, and the
    TD3 updates per frame and seconds per 1,000 updates: variants that train on a generation's frames at once
    make more updates per frame than TD3 in a short run (the generation that crosses `learning_starts` is
    trained on whole), so seconds per frame compare different amounts of work there."""
    header = ["environment", "algorithm", "seeds", "s / 10k frames", "frames/s", "updates/s (train phase)", "updates / frame",
              "s / 1k updates"] + [f"{p} %" for p in PHASES]
    rows, recs = [], []
    for e in sorted(g):
        for lab in sorted(g[e], key=_label_order):
            per10k, fps, ups, shares, upf, per1k = [], [], [], [], [], []
            for r in g[e][lab]:
                wall = _num(r.rows[-1].get("wall_s")) if r.rows else 0.0  # cumulative over the run, kept on resume
                frames = int(r.rows[-1]["frames"]) if r.rows else 0
                if wall <= 0 or frames <= 0:
                    continue
                per10k.append(wall / frames * 10000)
                fps.append(frames / wall)
                t_train = float(np.nansum(r.col("time_train")))
                n_updates = float(np.nansum(r.col("updates")))
                ups.append(n_updates / t_train if t_train > 0 else math.nan)
                upf.append(n_updates / frames)
                per1k.append(wall / n_updates * 1000 if n_updates > 0 else math.nan)
                tot = sum(float(np.nansum(r.col(f"time_{p}"))) for p in PHASES)
                shares.append([100 * float(np.nansum(r.col(f"time_{p}"))) / tot if tot > 0 else math.nan for p in PHASES])
            if not per10k:
                continue
            sh = np.nanmean(np.array(shares), axis=0)
            spread = f" ± {np.std(per10k):.1f}" if len(per10k) > 1 else ""
            rows.append([e, lab, str(len(per10k)), f"{np.mean(per10k):.1f}{spread}", f"{np.mean(fps):.1f}",
                         f"{np.nanmean(ups):.1f}", f"{np.mean(upf):.3f}", f"{np.nanmean(per1k):.1f}"] + [f"{x:.1f}" for x in sh])
            recs.append({"env": e, "algorithm": lab, "seeds": len(per10k), "s_per_10k_frames": round(float(np.mean(per10k)), 2),
                         "s_per_10k_std": round(float(np.std(per10k)), 2), "frames_per_s": round(float(np.mean(fps)), 2),
                         "updates_per_s_train": round(float(np.nanmean(ups)), 2), "updates_per_frame": round(float(np.mean(upf)), 4),
                         "s_per_1k_updates": round(float(np.nanmean(per1k)), 2),
                         **{f"share_{p}": round(float(x), 2) for p, x in zip(PHASES, sh)}})
    return header, rows, recs


def memg_table(g, profile: str | None):
    """Table XI style: the champion of every MEMG run on the test days, mean ± std over seeds per algorithm."""
    from .memg_eval import _load_run, evaluate

    header = ["algorithm", "seeds", "total cost (k$)", "carbon emission (t)"]
    rows, recs = [], []
    for lab in sorted(g.get(MEMG_ENV, {}), key=_label_order):
        res = [evaluate(_load_run(str(r.path))[0], profile) for r in g[MEMG_ENV][lab]]
        c, em = np.array([x.cost_k for x in res]), np.array([x.emission for x in res])
        rows.append([lab, str(len(res)), f"{c.mean():.2f} ± {c.std():.2f}", f"{em.mean():.1f} ± {em.std():.1f}"])
        recs.append({"algorithm": lab, "seeds": len(res), "cost_k_mean": round(float(c.mean()), 3), "cost_k_std": round(float(c.std()), 3),
                     "emission_t_mean": round(float(em.mean()), 3), "emission_t_std": round(float(em.std()), 3)})
    return header, rows, recs


def _label_order(label: str):
    base = label.split(" ")[0]
    order = ["td3", "operl", "gerl", "erl_os", "serl_os_ef", "pderl"]
    return (order.index(base) if base in order else len(order), label)


def markdown(header: list[str], rows: list[list[str]]) -> str:
    out = "| " + " | ".join(header) + " |\n|" + "|".join("---" for _ in header) + "|\n"
    return out + "".join("| " + " | ".join(r) + " |\n" for r in rows)


def write_csv(path: Path, recs: list[dict]) -> None:
    if not recs:
        return
    keys = list(dict.fromkeys(k for r in recs for k in r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, keys)
        w.writeheader()
        w.writerows(recs)


# ------------------------------------------------------------------ plots
def curve_on_grid(runs: list[Run], points: int = 50, which: str = "curve") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every run's test-score curve (`which`: "curve", the champion's; "rl_curve", the RL actor's), held (step)
    between test points, on one frames grid: mean and std."""
    curves = [getattr(r, which) for r in runs]
    end = min(c[-1][0] for c in curves)
    start = max(c[0][0] for c in curves)
    grid = np.linspace(start, end, points) if end > start else np.array([end])
    ys = []
    for c in curves:
        x, y = np.array([p[0] for p in c]), np.array([p[1] for p in c])
        ys.append(y[np.clip(np.searchsorted(x, grid, side="right") - 1, 0, len(y) - 1)])
    ys = np.array(ys)
    return grid, ys.mean(axis=0), ys.std(axis=0)


def plot_curves(env: str, labels: dict[str, list[Run]], path: Path, which: str = "curve") -> None:
    """Test score against frames, mean ± std over seeds, one line per label: the champion's (`curve`) or the RL
    actor's own (`rl_curve`: the paper's Fig. 2 / Fig. 6 comparison of the RL agent inside ERL with TD3 alone)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for lab in sorted(labels, key=_label_order):
        rs = [r for r in labels[lab] if getattr(r, which)]
        if not rs:
            continue
        x, m, s = curve_on_grid(rs, which=which)
        ax.plot(x, m, label=f"{lab} ({len(rs)} seeds)")
        ax.fill_between(x, m - s, m + s, alpha=0.2)
    ax.set_xlabel("frames")
    ax.set_ylabel(("RL actor's own test score" if which == "rl_curve" else "test score") + " (mean ± std over seeds)")
    ax.set_title(env if which == "curve" else f"{env}: the RL agent (td3: the agent alone)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_diagnostics(env: str, label: str, run: Run, path: Path) -> None:
    """Fig. 2 / Fig. 5 style and the other diagnostics, from one run's metrics.csv."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gen = run.col("generation")
    fig, axes = plt.subplots(3, 2, figsize=(11, 10))
    ax = axes[0, 0]
    ind = [[_num(x) for x in r.get("fitness_individuals", "").split(";")] if r.get("fitness_individuals") else [] for r in run.rows]
    n = max((len(v) for v in ind), default=0)
    for i in range(n):
        ax.plot(gen, [v[i] if i < len(v) else math.nan for v in ind], lw=0.8, alpha=0.7)
    ax.set_title(f"return of each of the {n} individuals (slot order)")
    ax.set_xlabel("generation")
    ax = axes[0, 1]
    tot, acc = run.col("filter_total"), run.col("filter_accepted")
    with np.errstate(invalid="ignore", divide="ignore"):
        rej = np.where(tot > 0, 100 * (tot - acc) / tot, np.nan)
    ax.plot(gen, rej, ".", ms=3, alpha=0.5, label="per generation")
    k = 10
    if len(rej) >= k:
        ax.plot(gen[k - 1:], np.convolve(np.nan_to_num(rej), np.ones(k) / k, mode="valid"), label=f"mean of {k}")
    ax.set_ylim(-5, 105)
    ax.set_title("population trajectories rejected by the filter (%)")
    ax.set_xlabel("generation")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    k = max(1, min(10, len(gen) // 5))
    if run.variant == "pderl":
        ax.plot(gen, run.col("distilled"), ".-", label="children by distillation crossover")
        ax.plot(gen, run.col("mutated"), ".-", label="individuals proximally mutated")
        ax.plot(gen, run.col("synced"), "|", label="RL actor copied in")
        ax.set_title("PDERL's operators per generation")
    else:
        for j, col in enumerate(("operator_sub1", "operator_sub2")):
            ops = [r.get(col, "") for r in run.rows]
            go = np.array([1.0 if o == "go" else 0.0 if o == "opm" else np.nan for o in ops])
            if np.isfinite(go).any():
                ax.plot(gen, go * 1.08 - 0.04 + 0.02 * j, "|", ms=5, alpha=0.5, color=f"C{j}")  # each choice
                roll = np.convolve(np.nan_to_num(go), np.ones(k) / k, mode="valid")
                ax.plot(gen[k - 1:], roll, color=f"C{j}", label=f"subpopulation {j + 1}: GO in {100 * np.nanmean(go):.0f} % of generations")
        ax.set_ylim(-0.1, 1.1)
        ax.set_ylabel(f"share of GO (mean of {k} generations)")
        ax.set_title("operator per subpopulation (ticks: choices)")
    ax.set_xlabel("generation")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    frames = run.col("frames")
    if np.isfinite(run.col("rl_fitness")).any() and np.isfinite(run.col("rl_explore")).any():
        ax.plot(frames, run.col("rl_fitness"), label="RL actor after training (noiseless evaluation)", lw=0.9)
    ax.plot(frames, run.col("rl_explore") if np.isfinite(run.col("rl_explore")).any() else run.col("rl_fitness"),
            label="RL agent's exploring episode", lw=0.7, alpha=0.6)
    ax.plot(frames, run.col("fitness_best"), label="population best", lw=0.9)
    ax.plot(frames, run.col("fitness_mean"), label="population mean", lw=0.9)
    if run.curve:
        ax.plot(*zip(*run.curve), "k.-", label="test score (champion)", lw=0.9)
    if run.rl_curve and run.variant != "td3":
        ax.plot(*zip(*run.rl_curve), "r.--", label="test score (RL actor)", lw=0.9)
    ax.set_title("RL agent beside the population")
    ax.set_xlabel("frames")
    ax.legend(fontsize=7)
    ax = axes[2, 0]
    for col, lab in (("div_actions", "between individuals"), ("rl_gap_actions", "individuals to the RL actor")):
        y = run.col(col)
        if np.isfinite(y).any():
            ax.plot(gen, y, lw=0.9, label=lab)
    ax.set_title("action disagreement on 256 probe states (RMS ÷ max_action)")
    ax.set_xlabel("generation")
    ax.legend(fontsize=8)
    ax = axes[2, 1]
    y = run.col("div_params")
    if np.isfinite(y).any():
        ax.plot(gen, y, lw=0.9)
    ax.set_title("mean pairwise parameter distance (L2)")
    ax.set_xlabel("generation")
    for a in axes.flat:
        a.grid(alpha=0.3)
    fig.suptitle(f"{label} on {env}, seed {run.seed}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def diagnostics_table(g: dict[str, dict[str, list[Run]]]) -> tuple[list[str], list[list[str]], list[dict]]:
    """Per environment and label, over seeds: the RL actor's final own test score, the share of population
    trajectories the filter kept, the share of GO per subpopulation, how often the RL actor was copied in, and
    the population's action disagreement (all generations; first and last quarter)."""
    header = ["environment", "algorithm", "seeds", "RL actor's final test score", "filter kept %", "GO sub1 %",
              "GO sub2 %", "synced %", "div_actions first ¼ → last ¼", "rl_gap_actions first ¼ → last ¼"]
    rows, recs = [], []

    def quarters(rs: list[Run], col: str) -> tuple[float, float]:
        a, b = [], []
        for r in rs:
            y = r.col(col)
            q = max(1, len(y) // 4)
            a.append(np.nanmean(y[:q]) if np.isfinite(y[:q]).any() else math.nan)
            b.append(np.nanmean(y[-q:]) if np.isfinite(y[-q:]).any() else math.nan)
        return float(np.nanmean(a)) if np.isfinite(a).any() else math.nan, float(np.nanmean(b)) if np.isfinite(b).any() else math.nan

    for e in sorted(g):
        for lab in sorted(g[e], key=_label_order):
            rs = g[e][lab]
            rl = np.array([r.rl_curve[-1][1] for r in rs if r.rl_curve])
            kept = [100 * np.nansum(r.col("filter_accepted")) / np.nansum(r.col("filter_total")) for r in rs
                    if np.nansum(r.col("filter_total")) > 0]
            go = [[100 * np.mean([x.get(c) == "go" for x in r.rows if x.get(c) in ("go", "opm")])
                   for r in rs if any(x.get(c) in ("go", "opm") for x in r.rows)] for c in ("operator_sub1", "operator_sub2")]
            pop = rs[0].variant != "td3"
            synced = [100 * np.nanmean(r.col("synced")) for r in rs if np.isfinite(r.col("synced")).any()] if pop else []
            d0, d1 = quarters(rs, "div_actions")
            g0, g1 = quarters(rs, "rl_gap_actions")

            def fmt(v, f="{:.1f}"):
                return "-" if not len(v) or not np.isfinite(np.mean(v)) else f.format(float(np.mean(v)))

            def arrow(a, b):
                return "-" if not (math.isfinite(a) and math.isfinite(b)) else f"{a:.3f} → {b:.3f}"
            rows.append([e, lab, str(len(rs)), (f"{rl.mean():.1f} ± {rl.std():.1f}" if len(rl) else "-"), fmt(kept),
                         fmt(go[0]), fmt(go[1]), fmt(synced), arrow(d0, d1), arrow(g0, g1)])
            recs.append({"env": e, "algorithm": lab, "seeds": len(rs), "rl_final_mean": round(float(rl.mean()), 3) if len(rl) else "",
                         "rl_final_std": round(float(rl.std()), 3) if len(rl) else "", "filter_kept_pct": fmt(kept),
                         "go_sub1_pct": fmt(go[0]), "go_sub2_pct": fmt(go[1]), "synced_pct": fmt(synced),
                         "div_actions_first": d0, "div_actions_last": d1, "rl_gap_first": g0, "rl_gap_last": g1})
    return header, rows, recs


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_=." else "_" for c in s)


def write_report(out: Path, to: Path, memg_profile: str | None = None) -> list[str]:
    """Write every table and plot; returns what it says about them (one line each)."""
    runs, notes = collect(out)
    to.mkdir(parents=True, exist_ok=True)
    said = [f"serl-suite report: {len(runs)} finished runs from {out}"] + notes
    if not runs:
        return said
    g = groups(runs)
    mujoco = sorted(e for e in g if not e.startswith(ANTMAZE_PREFIX) and e != MEMG_ENV)
    ant = sorted(e for e in g if e.startswith(ANTMAZE_PREFIX))
    md = []
    if mujoco:
        h, rows, recs = score_table(g, mujoco)
        (to / "scores.md").write_text(markdown(h, rows))
        write_csv(to / "scores.csv", recs)
        md.append("## Final test score, Mean ± Std (rank)\n\n" + markdown(h, rows))
    if ant:
        h, rows, recs = antmaze_table(g, ant)
        (to / "antmaze.md").write_text(markdown(h, rows))
        write_csv(to / "antmaze.csv", recs)
        md.append("## Ant-Maze, final test score Mean (Maximum, Median)\n\n" + markdown(h, rows))
    if MEMG_ENV in g:
        import os

        from .core.memg import PROFILE_ENV_VAR

        used = memg_profile or os.environ.get(PROFILE_ENV_VAR, "").strip() or "synthetic"
        h, rows, recs = memg_table(g, used)
        note = f"Test days of the profile `{used}`" + (" (the synthetic year: set $SERL_ROS_MEMG_CSV or --memg-profile "
                                                         "for the shared data)" if used == "synthetic" else "") + ".\n\n"
        (to / "memg.md").write_text(note + markdown(h, rows))
        write_csv(to / "memg.csv", [{**r, "profile": used} for r in recs])
        md.append("## Microgrid (Table XI style)\n\n" + note + markdown(h, rows))
        said.append(f"serl-suite report: Table XI on {used}")
    h, rows, recs = diagnostics_table(g)
    (to / "diagnostics.md").write_text(markdown(h, rows))
    write_csv(to / "diagnostics.csv", recs)
    md.append("## The RL agent, the filter, the operators, the population's spread\n\n" + markdown(h, rows))
    h, rows, recs = timing_table(g)
    (to / "timing.md").write_text(markdown(h, rows))
    write_csv(to / "timing.csv", recs)
    md.append("## Seconds per 10,000 frames and throughput by phase\n\n" + markdown(h, rows))
    for e, labels in g.items():
        if any(r.curve for rs in labels.values() for r in rs):
            p = to / f"curves_{_slug(e)}.png"
            plot_curves(e, labels, p)
            md.append(f"![{e}]({p.name})\n")
        if any(r.rl_curve for rs in labels.values() for r in rs):
            p = to / f"rl_curves_{_slug(e)}.png"
            plot_curves(e, labels, p, which="rl_curve")
            md.append(f"![{e}: the RL agent]({p.name})\n")
        for lab, rs in labels.items():
            if rs[0].variant != "td3":
                p = to / f"diag_{_slug(e)}_{_slug(lab)}.png"
                plot_diagnostics(e, lab, rs[0], p)
    (to / "report.md").write_text("\n".join(md))
    said.append(f"serl-suite report: tables and plots in {to} (report.md lists them)")
    return said

"""Every parameter of a run, typed and validated in one place.

The same names are used by `serl-train --set name=value`, by the ROS parameter files in `config/`
(`/**: ros__parameters:`) and by the nodes' `declare_parameter` calls, so a default lives here once.
A variant (``td3``, ``operl``, ``gerl``, ``erl_os``, ``serl_os_ef``) is a preset of three switches of the
one generation loop, never a copy of it (see `VARIANTS`).
"""

from __future__ import annotations

import re

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import yaml


class ConfigError(ValueError):
    """A parameter that is unknown, of the wrong type or out of range; the message names it and the fix."""


@dataclass(frozen=True)
class Variant:
    """The switches a variant sets. `operators`: 'ppo' (PPO selection), 'opm', 'go', 'pderl' (tournament
    selection, elites, distillation crossover, proximal mutation) or 'none' (no population). `sync`: 'if_better'
    (the trained RL actor is evaluated and copied over the worst individual when it beats it), 'periodic'
    (PDERL: copied over the worst every `sync_period` generations, unconditionally) or 'none'."""

    population: bool
    operators: str
    experience_filter: bool
    sampling: str  # 'mixed' (eq. 24-25) or 'uniform' (uniform over RB_rl ∪ RB_pop)
    description: str
    sync: str = "if_better"


VARIANTS: dict[str, Variant] = {
    "td3": Variant(False, "none", False, "uniform", "the RL agent alone (TD3)", sync="none"),
    "operl": Variant(True, "opm", False, "uniform", "ERL with opposite-based proximal mutation only"),
    "gerl": Variant(True, "go", False, "uniform", "ERL with the gradient optimization operator only"),
    "erl_os": Variant(True, "ppo", False, "uniform", "PPO operator selection, no filter, uniform sampling"),
    "serl_os_ef": Variant(True, "ppo", True, "mixed", "operator selection + experience filter + mixed sampling"),
    "pderl": Variant(True, "pderl", False, "uniform", "PDERL (Bodnar et al. 2020) with TD3: tournament selection, "
                     "distillation crossover, proximal mutation, one shared buffer", sync="periodic"),
}


def _p(default: Any, help: str, check: Callable[[Any], bool] | None = None, rule: str = "",
       bounds: tuple[float, float] | None = None) -> Any:
    """A parameter: default, one-line description, a range check, the allowed range in words and, for a
    number checked by a lambda, its inclusive bounds as ROS describes a range (see `ros_bounds`)."""
    return field(default=default, metadata={"help": help, "check": check, "rule": rule, "bounds": bounds})


INT_MAX = 2**63 - 1  # the ends of a ROS range with no upper bound
FLOAT_MAX = 1.7976931348623157e308


def _pos(x: Any) -> bool:
    return x > 0


def _nonneg(x: Any) -> bool:
    return x >= 0


def _prob(x: Any) -> bool:
    return 0.0 <= x <= 1.0


def _device_ok(x: Any) -> bool:
    return isinstance(x, str) and re.fullmatch(r"cpu|auto|cuda(:\d+)?", x) is not None


def _sizes(x: Any) -> bool:
    return len(x) >= 1 and all(v > 0 for v in x)


@dataclass(frozen=True)
class Config:
    """A run's parameters. Defaults are the paper's (Tables III-IV) unless a comment says otherwise."""

    # --- the run
    variant: str = _p("serl_os_ef", "algorithm variant", lambda v: v in VARIANTS, "one of " + ", ".join(VARIANTS))
    env_id: str = _p("Hopper-v5", "gymnasium environment id (HalfCheetah/Hopper/Walker2d/Ant -v5|-v4, AntMaze_*-v5, any Box-action id)")
    seed: int = _p(0, "random seed of the run", lambda v: 0 <= v < 2**31, "0 <= seed < 2^31", (0, 2**31 - 1))
    total_frames: int = _p(1_000_000, "budget T in environment steps (all population, OPM and RL episodes count)", _pos, "> 0")
    max_episode_steps: int = _p(0, "episode step limit; 0 keeps the environment's own", _nonneg, ">= 0")
    torch_threads: int = _p(0, "torch intra-op threads; 0 = all cores", _nonneg, ">= 0")
    record: bool = _p(False, "record status, metrics, /diagnostics and the RL actor at each synchronization as a "
                             "rosbag2 bag (MCAP) in <run_dir>/bags/ (serl_ros/bag.py)")
    # --- the variant's switches, for ablations ("" = the variant's own; see VARIANTS)
    operators: str = _p("", "override the variant's operators (population variants but pderl): ppo (the PPO "
                        "selector), coin (a fair coin per subpopulation and iteration), opm, go; empty = the variant's own",
                        lambda v: v in ("", "ppo", "coin", "opm", "go"), "'', ppo, coin, opm or go")
    experience_filter: str = _p("", "override the variant's experience filter: on, off; empty = the variant's own",
                                lambda v: v in ("", "on", "off"), "'', on or off")
    sampling: str = _p("", "override the variant's sampling: mixed (eq. 24-25), uniform (over RB_rl and RB_pop); "
                       "empty = the variant's own", lambda v: v in ("", "mixed", "uniform"), "'', mixed or uniform")
    device: str = _p("cpu", "torch device of the learner (TD3 updates and the gradient operator): cpu, cuda, cuda:N, "
                     "or auto (cuda when torch sees a GPU); rollouts and the population stay on the CPU", _device_ok,
                     "cpu, cuda, cuda:N or auto")
    # --- population (Table III)
    population_size: int = _p(10, "N, number of actors in the population", lambda v: v >= 2, ">= 2", (2, INT_MAX))
    elites: int = _p(-1, "elite individuals passed unchanged (psi*N); -1 = the variant's own (pderl: 20 % of N on "
                     "Hopper, Walker2d and Ant, 10 % elsewhere, at least 1, as PDERL's code; the others: 2, Table III)",
                     _nonneg, ">= 0 and < population_size, or -1 for the variant's own")
    eval_episodes: int = _p(0, "episodes per fitness evaluation; 0 = the variant's own (pderl: 3 on Hopper, 5 on "
                            "Walker2d, 1 elsewhere, as PDERL's code; the others: 1)", _pos, ">= 1, or 0 for the variant's own")
    # --- buffers (Table III)
    rb_rl_size: int = _p(0, "capacity of RB_rl, the RL agent's buffer; 0 = the variant's own (td3, pderl: "
                         "1,000,000 as in their published code; the others: 50,000, Table III)", _pos, "> 0, or 0 for the variant's own")
    rb_pop_size: int = _p(0, "capacity of RB_pop, the (filtered) population buffer; 0 = the variant's own "
                          "(pderl: 1,000,000; the others: 50,000)", _pos, "> 0, or 0 for the variant's own")
    individual_buffer_size: int = _p(8_000, "capacity of each individual's own buffer (OPM states)", _pos, "> 0")
    # --- TD3 (Fujimoto defaults)
    hidden_sizes: list = _p((256, 256), "hidden layer sizes of every actor and critic", _sizes, "a non-empty list of positive ints")
    actor_lr: float = _p(3e-4, "TD3 actor learning rate", _pos, "> 0")
    critic_lr: float = _p(3e-4, "TD3 critic learning rate", _pos, "> 0")
    gamma: float = _p(0.99, "discount factor", lambda v: 0.0 <= v < 1.0, "0 <= gamma < 1", (0.0, 1.0))
    tau: float = _p(0.005, "target network soft-update rate", lambda v: 0.0 < v <= 1.0, "0 < tau <= 1", (0.0, 1.0))
    policy_noise: float = _p(0.2, "target policy smoothing noise (x max_action)", _nonneg, ">= 0")
    noise_clip: float = _p(0.5, "target noise clip (x max_action)", _nonneg, ">= 0")
    policy_delay: int = _p(2, "critic updates per actor update", _pos, ">= 1")
    batch_size: int = _p(256, "B, TD3 mini-batch size", _pos, ">= 1")
    expl_noise: float = _p(0.1, "Gaussian exploration noise of the RL agent (x max_action)", _nonneg, ">= 0")
    learning_starts: int = _p(10_000, "no TD3 update before this many frames", _nonneg, ">= 0")
    updates_per_frame: float = _p(1.0, "TD3 updates per frame collected (as in PDERL)", _nonneg, ">= 0")
    rl_episodes: int = _p(1, "RL agent episodes per iteration", _pos, ">= 1")
    # --- dynamic mixed sampling (eq. 24-25)
    k: float = _p(0.2, "k of m = k(1 - t/T)", _prob, "0 <= k <= 1")
    # --- experience filter (Algorithm 1)
    beta: float = _p(0.25, "beta, the filter's tolerance", lambda v: 0.0 < v < 1.0, "0 < beta < 1", (0.0, 1.0))
    # --- opposite-based proximal mutation (eq. 21-23)
    sigma: float = _p(0.0, "mutation magnitude: x ~ N(0, sigma^2 I); 0 = the variant's own (pderl: 0.05, PDERL's "
                      "mut_mag default; the others: 0.01, Table III)", _pos, "> 0, or 0 for the variant's own")
    n_m: int = _p(256, "N_M, states sampled for the sensitivity", _pos, ">= 1")
    alpha_max: float = _p(1.5, "cap of the opposite-mutation scale alpha", _nonneg, ">= 0")
    sensitivity_floor: float = _p(0.01, "lower clamp of the sensitivity s_e (PDERL's)", _pos, "> 0")
    # --- gradient optimization operator
    go_prob: float = _p(0.9, "probability that an individual gets the gradient steps", _prob, "0 <= p <= 1")
    go_steps: int = _p(100, "actor-gradient steps through the RL critic", _nonneg, ">= 0")
    go_lr: float = _p(3e-4, "Adam learning rate of those steps", _pos, "> 0")
    go_batch: int = _p(256, "states per gradient step, from RB_pop ∪ RB_rl", _pos, ">= 1")
    # --- synchronization
    sync_period: int = _p(0, "generations between synchronizations; 0 = the variant's own (pderl: 1 on Hopper, "
                          "Walker2d and Ant, 10 elsewhere, as PDERL's code; the others: 1, every iteration)", _pos,
                          ">= 1, or 0 for the variant's own")
    # --- PDERL's operators (variant pderl; Bodnar et al. 2020, the published code's values)
    tournament_size: int = _p(3, "pderl: individuals per selection tournament", _pos, ">= 1")
    mutation_prob: float = _p(0.9, "pderl: probability that a non-elite individual is proximally mutated", _prob, "0 <= p <= 1")
    distil_epochs: int = _p(12, "pderl: epochs of Q-filtered behaviour cloning per distillation crossover", _pos, ">= 1")
    distil_batch: int = _p(128, "pderl: states per behaviour-cloning step", _pos, ">= 1")
    distil_lr: float = _p(1e-3, "pderl: Adam learning rate of the distillation", _pos, "> 0")
    # --- PPO operator selector (Table IV)
    ppo_hidden: list = _p((64, 32), "PPO actor and critic hidden sizes", _sizes, "a non-empty list of positive ints")
    ppo_lr: float = _p(3e-4, "PPO Adam learning rate", _pos, "> 0")
    ppo_gamma: float = _p(0.99, "PPO discount", lambda v: 0.0 <= v <= 1.0, "0 <= gamma <= 1", (0.0, 1.0))
    ppo_clip: float = _p(0.2, "PPO clip range", _pos, "> 0")
    ppo_gae_lambda: float = _p(0.95, "GAE lambda", _prob, "0 <= lambda <= 1")
    ppo_epochs: int = _p(4, "PPO epochs per update", _pos, ">= 1")
    ppo_minibatch: int = _p(5, "PPO minibatch size", _pos, ">= 1")
    ppo_steps_per_update: int = _p(20, "operator decisions per PPO update", _pos, ">= 1")
    # --- testing and checkpoints
    test_every: int = _p(10_000, "frames between test-score measurements", _pos, "> 0")
    test_episodes: int = _p(5, "noiseless episodes per test", _pos, ">= 1")
    checkpoint_every: int = _p(0, "also checkpoint every this many generations; 0 = by time only", _nonneg, ">= 0")
    checkpoint_seconds: float = _p(60.0, "checkpoint when this long has passed since the last one (and at the end)", _pos, "> 0")

    def __post_init__(self) -> None:
        # the parameters left at their "variant's own" value (AUTO) take it now, so that every process that
        # builds a Config from the same values (serl-train, each node) holds the same numbers
        for name, (sentinel, rule) in AUTO.items():
            if getattr(self, name) == sentinel:
                object.__setattr__(self, name, rule(self.variant, self.env_id))
        if self.elites == -1:
            n = self.population_size
            object.__setattr__(self, "elites", max(1, int(_elites_fraction(self.variant, self.env_id) * n))
                               if self.variant == "pderl" else min(2, max(n - 1, 0)))

    # ------------------------------------------------------------------ derived
    @property
    def variant_spec(self) -> Variant:
        """The variant's switches, with the ablation overrides (`operators`, `experience_filter`, `sampling`)."""
        v = VARIANTS[self.variant]
        changes: dict[str, Any] = {}
        if self.operators:
            changes["operators"] = self.operators
        if self.experience_filter:
            changes["experience_filter"] = self.experience_filter == "on"
        if self.sampling:
            changes["sampling"] = self.sampling
        return dataclasses.replace(v, **changes) if changes else v

    @property
    def t_frac_denominator(self) -> int:
        return self.total_frames

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden_sizes"] = list(self.hidden_sizes)
        d["ppo_hidden"] = list(self.ppo_hidden)
        return d

    def replace(self, **changes: Any) -> "Config":
        return from_dict({**self.to_dict(), **changes})


def env_family(env_id: str) -> str:
    """'Hopper' for 'Hopper-v5', 'AntMaze_UMaze' for 'AntMaze_UMaze-v5', the id itself otherwise."""
    return re.sub(r"-v\d+$", "", env_id.split("/")[-1])


def _buffer_rl(variant: str, env_id: str) -> int:
    # TD3's own code (Fujimoto) and PDERL's keep 1e6 transitions; SERL-OS-EF's Table III: 50,000
    return 1_000_000 if variant in ("td3", "pderl") else 50_000


def _buffer_pop(variant: str, env_id: str) -> int:
    return 1_000_000 if variant == "pderl" else 50_000


# PDERL's parameters.py sets these per environment; elsewhere (other environments, the Ant-Maze) its 'else'.
def _eval_episodes(variant: str, env_id: str) -> int:
    return {"Hopper": 3, "Walker2d": 5}.get(env_family(env_id), 1) if variant == "pderl" else 1


def _elites_fraction(variant: str, env_id: str) -> float:
    return 0.2 if env_family(env_id) in ("Hopper", "Walker2d", "Ant") else 0.1


def _sigma(variant: str, env_id: str) -> float:
    return 0.05 if variant == "pderl" else 0.01


def _sync_period(variant: str, env_id: str) -> int:
    if variant != "pderl":
        return 1
    return 1 if env_family(env_id) in ("Hopper", "Walker2d", "Ant") else 10


# name -> (the value that means "the variant's own", the rule that gives it from (variant, env_id))
AUTO: dict[str, tuple[Any, Callable[[str, str], Any]]] = {
    "rb_rl_size": (0, _buffer_rl),
    "rb_pop_size": (0, _buffer_pop),
    "eval_episodes": (0, _eval_episodes),
    "sigma": (0.0, _sigma),
    "sync_period": (0, _sync_period),
    # elites depend on the population size too: resolved in Config.__post_init__
}

FIELDS: dict[str, dataclasses.Field] = {f.name: f for f in dataclasses.fields(Config)}
_TYPES: dict[str, type] = {
    f.name: (list if f.name in ("hidden_sizes", "ppo_hidden") else type(f.default)) for f in dataclasses.fields(Config)
}


def raw_defaults() -> dict[str, Any]:
    """Every parameter's declared default, before the variant's own values (AUTO) are filled in."""
    return {name: (list(f.default) if isinstance(f.default, tuple) else f.default) for name, f in FIELDS.items()}


def param_type(name: str) -> type:
    return _TYPES[name]


def param_help(name: str) -> str:
    f = FIELDS[name]
    rule = f.metadata["rule"]
    return f.metadata["help"] + (f" ({rule})" if rule else "")


def _bounds_of(check: Callable | None, kind: type, explicit: tuple | None) -> tuple[float, float] | None:
    if explicit is not None:
        return explicit
    top = INT_MAX if kind is int else FLOAT_MAX
    if check is _pos:
        return (1, top) if kind is int else (0.0, top)  # a float > 0: the inclusive hull; the rule says "> 0"
    if check is _nonneg:
        return (0, top) if kind is int else (0.0, top)
    if check is _prob:
        return (0.0, 1.0)
    return None


def ros_bounds(name: str) -> tuple[float, float] | None:
    """The inclusive [from, to] of a numeric parameter's range, as a ROS ParameterDescriptor states it
    (IntegerRange / FloatingPointRange), from the same check the validation uses; None when there is none
    (a string, a list, a set of values). An open end (`> 0`) is its closed hull here; the descriptor's
    additional_constraints carry the exact rule."""
    if name in SYSTEM:
        p = SYSTEM[name]
        kind = type(p.default)
        return _bounds_of(p.check, kind, p.bounds) if kind in (int, float) else None
    f = FIELDS[name]
    kind = _TYPES[name]
    return _bounds_of(f.metadata["check"], kind, f.metadata["bounds"]) if kind in (int, float) else None


def _coerce(name: str, value: Any) -> Any:
    return _coerce_as(name, _TYPES[name], value, param_help(name))


def _coerce_as(name: str, want: type, value: Any, help: str) -> Any:
    bad = ConfigError(f"parameter '{name}': {value!r} is not a {want.__name__}; {help}")
    if want is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        raise bad
    if want is int:
        if isinstance(value, bool):
            raise bad
        if isinstance(value, int):
            return value
        if isinstance(value, float) and math.isfinite(value) and value.is_integer():
            return int(value)  # 2e4 from YAML or --set
        if isinstance(value, str):
            try:
                parsed = yaml.safe_load(value)
            except yaml.YAMLError:
                raise bad from None
            if isinstance(parsed, str):
                raise bad
            return _coerce_as(name, want, parsed, help)
        raise bad
    if want is float:
        if isinstance(value, bool):
            raise bad
        if isinstance(value, (int, float)):
            if not math.isfinite(float(value)):
                raise ConfigError(f"parameter '{name}': {value!r} is not finite; {help}")
            return float(value)
        if isinstance(value, str):
            try:
                return _coerce_as(name, want, float(value), help)
            except ValueError:
                raise bad from None
        raise bad
    if want is list:
        if isinstance(value, str):
            try:
                value = yaml.safe_load(value)
            except yaml.YAMLError:
                raise bad from None
        if isinstance(value, (list, tuple)) and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            return tuple(value)
        raise bad
    if want is str:
        if isinstance(value, str):
            return value
        raise bad
    raise AssertionError(name)


def from_dict(values: dict[str, Any]) -> Config:
    """Build and validate a Config. Unknown names, wrong types and out-of-range values raise ConfigError."""
    unknown = sorted(set(values) - set(FIELDS))
    if unknown:
        import difflib

        hints = []
        for u in unknown:
            close = difflib.get_close_matches(u, FIELDS, n=1)
            hints.append(f"'{u}'" + (f" (did you mean '{close[0]}'?)" if close else ""))
        raise ConfigError(
            f"unknown parameter {', '.join(hints)}; known parameters: {', '.join(FIELDS)} "
            "(see `serl-train --list-params`)"
        )
    coerced = {name: _coerce(name, v) for name, v in values.items()}
    cfg = Config(**coerced)
    validate(cfg)
    return cfg


def validate(cfg: Config) -> None:
    for name, f in FIELDS.items():
        check = f.metadata["check"]
        value = getattr(cfg, name)
        if check is not None and not check(value):
            raise ConfigError(f"parameter '{name}' = {value!r} is out of range: allowed {f.metadata['rule']}")
    if cfg.elites >= cfg.population_size:
        raise ConfigError(
            f"parameter 'elites' = {cfg.elites} must be < population_size = {cfg.population_size} "
            "(the worst individual must be free to be replaced on synchronization)"
        )
    base = VARIANTS[cfg.variant]
    if (cfg.operators or cfg.experience_filter) and (not base.population or base.operators == "pderl"):
        raise ConfigError(
            f"parameters 'operators' and 'experience_filter' switch parts of the SERL-OS-EF family; variant "
            f"'{cfg.variant}' has {'no population' if not base.population else 'its own epoch'}: leave them empty"
        )
    if cfg.ppo_minibatch > cfg.ppo_steps_per_update:
        raise ConfigError(
            f"parameter 'ppo_minibatch' = {cfg.ppo_minibatch} must be <= ppo_steps_per_update = {cfg.ppo_steps_per_update}"
        )
    from .envs import EnvSpecError, check_env_id

    try:
        check_env_id(cfg.env_id, probe=True)  # builds it once: catches a discrete action space too
    except EnvSpecError as e:
        raise ConfigError(f"parameter 'env_id': {e}") from None


@dataclass(frozen=True)
class SystemParam:
    """A parameter of the node system (not of the algorithm): default, description, range check, the allowed
    range in words, and the nodes that act on it. Every node declares every one of them, so one parameters
    file serves the whole run and the coordinator hands its values on to the nodes it starts."""

    default: Any
    help: str
    check: Callable[[Any], bool] | None = None
    rule: str = ""
    used_by: str = "every node"
    live: bool = False  # a running node takes a new value (`ros2 param set`); the others are read-only
    bounds: tuple[float, float] | None = None  # for a check by lambda: its inclusive range (ros_bounds)


_ROS_NAME = re.compile(r"/?[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*/?")

SYSTEM: dict[str, SystemParam] = {
    "namespace": SystemParam("/serl", "prefix of every topic and service of this run (two runs can share a ROS domain)",
                             lambda s: _ROS_NAME.fullmatch(s) is not None, "a ROS name such as /serl or /lab/run1"),
    "run_dir": SystemParam("", "run directory (config.yaml, metrics.csv, learning_curve.png, checkpoint.pt); a node "
                               "started by hand reads the run key from it"),
    "resume": SystemParam("", "coordinator: a run directory to continue; evolution, learner: the checkpoint.pt to "
                              "load their part of the state from", used_by="coordinator, evolution, learner"),
    "heartbeat_period": SystemParam(1.0, "seconds between heartbeats on /diagnostics", _pos, "> 0"),
    "use_sim_time": SystemParam(False, "declared by ROS itself; serl_ros runs on wall time (its heartbeats and "
                                       "timeouts are seconds of the machine's clock)",
                                lambda v: v is False, "false (start the node without use_sim_time)"),
    "sync_mode": SystemParam("strict", "strict (reproduces serl-train) or async (the learner trains while workers "
                                       "roll out)", lambda s: s in ("strict", "async"), "strict or async",
                             used_by="coordinator, learner"),
    "spawn": SystemParam(True, "start the other nodes as child processes (false: wait for nodes started elsewhere)",
                         used_by="coordinator"),
    "workers": SystemParam(1, "number of rollout workers to spawn", lambda n: n >= 1, ">= 1", used_by="coordinator",
                           bounds=(1, INT_MAX)),
    "heartbeat_timeout": SystemParam(5.0, "seconds without a heartbeat after which a node is reported stale", _pos,
                                     "> 0", used_by="coordinator", live=True),
    "start_timeout": SystemParam(120.0, "seconds to wait for the nodes of the run to appear", _pos, "> 0",
                                 used_by="coordinator"),
    "generation_timeout": SystemParam(0.0, "fail the run when one generation takes longer than this many seconds "
                                           "(0: no limit)", _nonneg, ">= 0", used_by="coordinator", live=True),
    "command_retry": SystemParam(10.0, "seconds after which run_generation, checkpoint or restore is sent again while "
                                       "its answer has not come (the command or the answer may be lost)", _pos, "> 0",
                                 used_by="coordinator", live=True),
    "stall_timeout": SystemParam(60.0, "seconds after which a run that waits on a lost message (the learner for the "
                                       "data of a request; evolution for the filter's decisions, or for a learner "
                                       "with no request in hand) goes back to the last checkpoint with a new learner "
                                       "(0: never)", _nonneg, ">= 0", used_by="coordinator", live=True),
    "restart_limit": SystemParam(3, "restarts of the learner (and of each spawned rollout worker) allowed within "
                                    "restart_window; one more fails the run (exit 1)", _nonneg, ">= 0",
                                 used_by="coordinator", live=True),
    "restart_window": SystemParam(600.0, "seconds over which restart_limit counts", _pos, "> 0",
                                  used_by="coordinator", live=True),
    "worker_timeout": SystemParam(5.0, "seconds without a heartbeat after which a rollout worker is lost", _pos,
                                  "> 0", used_by="evolution", live=True),
    "jobs_in_flight": SystemParam(4, "jobs sent ahead to each rollout worker before its first result is back",
                                  lambda n: n >= 1, ">= 1", used_by="evolution", bounds=(1, INT_MAX)),
    "job_retry": SystemParam(60.0, "seconds after which a job with no result is sent again, to the same live worker "
                                   "(a lost message; the late duplicate is ignored); 0: never", _nonneg, ">= 0",
                             used_by="evolution", live=True),
    "data_retry": SystemParam(10.0, "seconds the experience filter (for its decisions) or the learner (for the data a "
                                    "request names) may lack a result that evolution holds before evolution sends it "
                                    "to them again (its worker died before every reader had it); 0: never",
                              _nonneg, ">= 0", used_by="evolution", live=True),
}

# Keys that belong to the ROS node system, accepted in shared parameter files and checked, but not used, by the
# in-process trainer, so that one YAML serves both.
SYSTEM_KEYS = frozenset(SYSTEM)


def system_help(name: str) -> str:
    p = SYSTEM[name]
    return p.help + (f" ({p.rule})" if p.rule else "") + f" [{p.used_by}]"


def system_defaults() -> dict[str, Any]:
    return {name: p.default for name, p in SYSTEM.items()}


def system_values(values: dict[str, Any]) -> dict[str, Any]:
    """The node system's parameters: `values` (names of SYSTEM only) coerced to their declared types and range
    checked over the defaults. A wrong type or value raises ConfigError naming the parameter and its range."""
    unknown = sorted(set(values) - set(SYSTEM))
    if unknown:
        raise ConfigError(f"unknown system parameter {', '.join(map(repr, unknown))}; known: {', '.join(SYSTEM)}")
    out = system_defaults()
    for name, value in values.items():
        p = SYSTEM[name]
        v = _coerce_as(name, type(p.default), value, system_help(name))
        if p.check is not None and not p.check(v):
            shown = str(v).lower() if isinstance(v, bool) else repr(v)
            raise ConfigError(f"parameter '{name}' = {shown}: must be {p.rule}; {p.help}")
        out[name] = v
    return out


def read_params_file(path: str | Path) -> dict[str, Any]:
    """Read a ROS 2 parameters YAML (`/**:` or `<node>:` sections holding `ros__parameters`).

    Sections are merged in file order, `/**` first, so a node section can override the wildcard one.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file '{path}' does not exist; pass a ROS parameters YAML such as config/default.yaml")
    try:
        doc = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"config file '{path}' is not valid YAML: {e}") from None
    if not isinstance(doc, dict) or not doc:
        raise ConfigError(f"config file '{path}' must map node names (e.g. '/**') to {{ros__parameters: {{...}}}}")
    sections = sorted(doc.items(), key=lambda kv: kv[0] != "/**")
    merged: dict[str, Any] = {}
    for node, body in sections:
        if not isinstance(body, dict) or "ros__parameters" not in body or not isinstance(body["ros__parameters"], dict):
            raise ConfigError(
                f"config file '{path}': section '{node}' has no 'ros__parameters' mapping "
                "(expected '/**:\\n  ros__parameters:\\n    name: value')"
            )
        merged.update(body["ros__parameters"])
    return merged


def parse_set(items: list[str]) -> dict[str, Any]:
    """`--set name=value` items into a dict of strings (coerced later against the declared types)."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set '{item}' is not name=value (for example --set env_id=Hopper-v5)")
        name, value = item.split("=", 1)
        out[name.strip()] = value.strip()
    return out


def load_config(path: str | Path | None, overrides: dict[str, Any] | None = None) -> tuple[Config, dict[str, Any]]:
    """Config from an optional parameters file plus overrides. Returns (config, the node system's parameters)."""
    values: dict[str, Any] = read_params_file(path) if path is not None else {}
    values.update(overrides or {})
    system = system_values({k: values.pop(k) for k in list(values) if k in SYSTEM_KEYS})
    return from_dict(values), system


def to_params_yaml(cfg: Config, extra: dict[str, Any] | None = None) -> str:
    """The config as a ROS parameters file (what a run directory keeps as config.yaml)."""
    params = {**cfg.to_dict(), **(extra or {})}
    return yaml.safe_dump({"/**": {"ros__parameters": params}}, sort_keys=False)

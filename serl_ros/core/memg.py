"""The low-carbon multi-energy microgrid (MEMG) task of the paper (Section IV-E, Table XI) as a gymnasium env.

Registered as ``serl_ros/MEMG-v0`` when this module is imported (``serl_ros.core.envs.make_env`` imports it
for any ``serl_ros/...`` id). It implements the *corrected* model of the project's design note MEMG.md;
docs/memg.md lists the equations and every difference from the reference model.

One episode is one day: 24 hourly steps, ``terminated=True`` after hour 23, and the env never resets
itself. The state (7, each in [0, 1]) is ``[SoC_es, SoC_ts, price, electric load, heat load, PV, t/24]``;
the action (5, in [-1, 1]) sets, with ``u = (a + 1)/2``, the CHP output ``200 u1`` kW, the gas boiler
``300 u2`` kW, the electric and thermal storage power ``(2 u3 − 1)·20`` and ``(2 u4 − 1)·20`` kW (charging
when > 0) and the PV used ``PV · u5``. The reward is minus the hour's cost in $; ``info`` carries the cost
($, positive = money spent), the emission (t) and every component.

Profiles (``profile_path``):

* ``None`` (the default, and what ``gym.make("serl_ros/MEMG-v0")`` / ``serl-train`` use): the CSV named by
  the environment variable ``SERL_ROS_MEMG_CSV`` when it is set and non-empty, else the seeded synthetic
  year (:func:`serl_ros.core.memg_profiles.synthetic_year`), flagged ``info["synthetic"] = True``;
* a path: that CSV (schema ``date,hour,GC,GG,Heat``), validated by ``load_profile``;
* ``"synthetic"``: the synthetic year even when ``SERL_ROS_MEMG_CSV`` is set;
* a :class:`Profile` object.

``mode="train"`` draws a training day from ``self.np_random`` at each ``reset`` (so ``reset(seed=s)`` fixes
the day); ``mode="test"`` walks the test days in calendar order across resets, wrapping around.
``reset(options={"day": k})`` picks day index ``k`` of the current mode's list (the walk continues from
``k + 1``).

This module is part of ``serl_ros.core`` and never imports rclpy.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .memg_profiles import HOURS, MinMax, Profile, ProfileError, load_profile, synthetic_year

__all__ = [
    "ENV_ID",
    "PROFILE_ENV_VAR",
    "MEMGEnv",
    "Profile",
    "ProfileError",
    "resolve_profile",
    "carbon_price",
    "carbon_cost",
    "green_certificate",
    "emission",
    "free_quota",
    "chp_output",
    "chp_cost",
    "boiler_output",
    "boiler_cost",
    "storage_limits",
    "storage_soc_after",
    "heat_balance",
    "register",
]

ENV_ID = "serl_ros/MEMG-v0"
#: Environment variable naming the profile CSV used when ``profile_path`` is None.
PROFILE_ENV_VAR = "SERL_ROS_MEMG_CSV"

# ------------------------------------------------------------------------------------ parameters (MEMG.md)
CHP_MAX = 200.0  # kWe
CHP_HEAT_RATIO = 1.2  # H_CHP = 1.2 P_CHP
CHP_RAMP = 60.0  # kW/h, up and down
CHP_COST = (0.176, 0.135, 4e-6)  # $/h: a + b P + c P^2 (a charged every hour, also when off)
GB_MAX = 300.0  # kWth
GB_RAMP = 90.0  # kW/h, up and down
GB_GAS_PRICE = 0.4  # $/m^3
GB_EFFICIENCY = 0.8  # gas = H / 0.8
GB_OM = 0.2  # $/kWh heat
STORAGE_CAPACITY = 200.0  # kWh, electric and thermal alike
STORAGE_POWER = 20.0  # kW per hour, charge and discharge
STORAGE_EFFICIENCY = 0.95  # charge and discharge
STORAGE_OM = 0.1  # $/kWh throughput (measured at the bus)
SOC_MIN, SOC_MAX, SOC_START = 0.2, 1.0, 0.5
PV_OM = 0.02  # $/kWh used
#: Electricity import price, $/kWh, hours 0..23; export earns EXPORT_RATIO times it.
IMPORT_PRICE: tuple[float, ...] = (
    0.2652, 0.2580, 0.2547, 0.2528, 0.2517, 0.2543, 0.2857, 0.3238, 0.3399, 0.3452, 0.3397, 0.3364,
    0.3339, 0.3257, 0.3292, 0.3211, 0.3217, 0.3297, 0.3474, 0.3424, 0.3232, 0.3261, 0.2993, 0.2831,
)  # fmt: skip
EXPORT_RATIO = 0.8
HEAT_PRICE = 0.48  # $/kWh from the heat network; no heat export
# Emission factors (t per kWh of the hour) and free quota factors.
EF_GRID, EF_HEAT_IMPORT, EF_CHP_HEAT, EF_GB_HEAT = 0.0072, 0.0084, 0.0048, 0.0056
QF_CHP_HEAT, QF_GB_HEAT = 0.0072, 0.006
# Integral carbon price.
CARBON_C, CARBON_D, CARBON_S, CARBON_R = 4.0, 3.0, 0.5, 0.3  # $/t, t, -, -
CARBON_TOP_SLOPE = 1.2  # lambda grows at 1.2 s beyond 2d
# Green certificates.
CERT_PRICE = 20.0  # $/MWh
CERT_QUOTA = 0.15  # renewable share required of the electricity produced (P_CHP + PV used)

_PRICE_NORM = MinMax(min(IMPORT_PRICE), max(IMPORT_PRICE))


# ------------------------------------------------------------------------------------ pure model functions
def carbon_price(x: float, c: float = CARBON_C, d: float = CARBON_D, s: float = CARBON_S, r: float = CARBON_R) -> float:
    """MEMG.md's piecewise carbon price λ(x) ($/t) at the net emission x = e − q (t).

    λ = −(1+r)c + s(x+d) for x < −d; −(1+r)c for −d ≤ x < 0; c for 0 ≤ x < d; c + s(x−d) for d ≤ x < 2d;
    c + s·d + 1.2·s(x−2d) for x ≥ 2d. A negative λ is the price received for allowances sold.
    """
    if x < -d:
        return -(1.0 + r) * c + s * (x + d)
    if x < 0.0:
        return -(1.0 + r) * c
    if x < d:
        return c
    if x < 2.0 * d:
        return c + s * (x - d)
    return c + s * d + CARBON_TOP_SLOPE * s * (x - 2.0 * d)


def carbon_cost(x: float, c: float = CARBON_C, d: float = CARBON_D, s: float = CARBON_S, r: float = CARBON_R) -> float:
    """The carbon cost C(x) ($) of the net emission x = e − q (t): MEMG.md's C = ∫₀ˣ λ(u) du, in closed form.

    Positive x (emission above the free quota) buys allowances, C > 0. Negative x sells the surplus |x|
    at the price −λ(u) > 0 for each tonne u ∈ [x, 0], which is the revenue ``∫ₓ⁰ λ(u) du < 0``: MEMG.md
    asks for "a revenue when x < 0", while a literal ∫₀ˣ λ with λ < 0 there would be positive (selling
    would cost money), so the integral is taken over the traded amount, C(x) = ∫₀ˣ |λ(u)| du. Per segment:

    * x < −d:        C = (1+r)c·x − (s/2)(x+d)²
    * −d ≤ x < 0:    C = (1+r)c·x
    * 0 ≤ x < d:     C = c·x
    * d ≤ x < 2d:    C = c·x + (s/2)(x−d)²
    * x ≥ 2d:        C = 2cd + (s/2)d² + (c + s·d)(x−2d) + (1.2 s/2)(x−2d)²

    C is continuous and increasing in x (C(0) = 0).
    """
    if x < -d:
        return (1.0 + r) * c * x - 0.5 * s * (x + d) ** 2
    if x < 0.0:
        return (1.0 + r) * c * x
    if x < d:
        return c * x
    if x < 2.0 * d:
        return c * x + 0.5 * s * (x - d) ** 2
    y = x - 2.0 * d
    return 2.0 * c * d + 0.5 * s * d * d + (c + s * d) * y + 0.5 * CARBON_TOP_SLOPE * s * y * y


def green_certificate(pv_used_kw: float, p_chp_kw: float) -> float:
    """Green-certificate revenue G ($) of one hour (MEMG.md): G = 20 $/MWh × (PV_used − 0.15 (P_CHP + PV_used)).

    Energies in MWh (kW × 1 h / 1000). G > 0 (PV above 15 % of the electricity produced) is a revenue and is
    *subtracted* from the cost; G < 0 is certificates bought, a cost.
    """
    return CERT_PRICE * (pv_used_kw - CERT_QUOTA * (p_chp_kw + pv_used_kw)) / 1000.0


def emission(grid_import_kw: float, heat_import_kw: float, h_chp_kw: float, h_gb_kw: float) -> float:
    """Gross carbon emission e (t) of one hour: 0.0072·P_grid,import + 0.0084·H_import + 0.0048·H_CHP + 0.0056·H_GB."""
    return EF_GRID * grid_import_kw + EF_HEAT_IMPORT * heat_import_kw + EF_CHP_HEAT * h_chp_kw + EF_GB_HEAT * h_gb_kw


def free_quota(h_chp_kw: float, h_gb_kw: float) -> float:
    """Free carbon quota q (t) of one hour: 0.0072·H_CHP + 0.006·H_GB."""
    return QF_CHP_HEAT * h_chp_kw + QF_GB_HEAT * h_gb_kw


def _ramped(request: float, prev: float, lo: float, hi: float, ramp: float) -> float:
    low = max(lo, prev - ramp)
    high = min(hi, prev + ramp)
    return min(max(request, low), high)


def chp_output(request_kw: float, prev_kw: float) -> float:
    """CHP electric output (kW): the request clipped to [0, 200] and to prev ± 60 kW (ramp, both ways)."""
    return _ramped(request_kw, prev_kw, 0.0, CHP_MAX, CHP_RAMP)


def boiler_output(request_kw: float, prev_kw: float) -> float:
    """Gas-boiler heat output (kW): the request clipped to [0, 300] and to prev ± 90 kW (ramp, both ways)."""
    return _ramped(request_kw, prev_kw, 0.0, GB_MAX, GB_RAMP)


def chp_cost(p_kw: float) -> float:
    """CHP cost ($/h): 0.176 + 0.135·P + 4e-6·P², as MEMG.md writes it — the 0.176 $/h constant is charged
    every hour, also when P = 0 (as in the reference: 0.53 k$ over the 125 test days)."""
    a, b, c = CHP_COST
    return a + b * p_kw + c * p_kw * p_kw


def boiler_cost(h_kw: float) -> float:
    """Gas-boiler cost ($/h): fuel 0.4 $/m³ × H/0.8 plus O&M 0.2 $/kWh × H (read literally: 0.7 $/kWh)."""
    return GB_GAS_PRICE * h_kw / GB_EFFICIENCY + GB_OM * h_kw


def storage_limits(soc: float) -> tuple[float, float]:
    """(max discharge, max charge) power (kW, ≥ 0, at the bus) for one hour from state of charge ``soc``.

    Charging P stores 0.95·P, discharging P draws P/0.95 from the store (200 kWh); the power limit is
    20 kW and the SoC must stay in [0.2, 1.0]: charge ≤ (1 − SoC)·200/0.95, discharge ≤ (SoC − 0.2)·200·0.95.
    """
    max_charge = min(STORAGE_POWER, (SOC_MAX - soc) * STORAGE_CAPACITY / STORAGE_EFFICIENCY)
    max_discharge = min(STORAGE_POWER, (soc - SOC_MIN) * STORAGE_CAPACITY * STORAGE_EFFICIENCY)
    return max(0.0, max_discharge), max(0.0, max_charge)


def storage_soc_after(soc: float, power_kw: float) -> float:
    """SoC after one hour at bus power ``power_kw`` (> 0 charging): SoC + 0.95·P/200, or SoC + P/(0.95·200).

    The power must lie within :func:`storage_limits`; the result is clamped to [0.2, 1.0] only against
    floating-point rounding (≤ 1e-15).
    """
    if power_kw >= 0.0:
        new = soc + STORAGE_EFFICIENCY * power_kw / STORAGE_CAPACITY
    else:
        new = soc + power_kw / (STORAGE_EFFICIENCY * STORAGE_CAPACITY)
    return min(SOC_MAX, max(SOC_MIN, new))


def heat_balance(supply_kw: float, load_kw: float, request_kw: float, soc: float) -> tuple[float, float, float]:
    """Thermal storage power, heat purchase and heat dump (kW) of one hour: (P_ts, H_import, H_dump).

    The request (> 0 charging) is first clipped to the storage limits. Then the corrected rule of MEMG.md:
    surplus heat (CHP + boiler − load beyond what the storage already takes) charges the thermal storage
    up to its limit and only the rest is dumped, so the storage never discharges into a surplus (it
    discharges at most the deficit); a deficit is bought from the heat network. Balance:
    ``load + P_ts + H_dump = supply + H_import``, with at most one of H_import, H_dump non-zero.
    """
    max_dis, max_chg = storage_limits(soc)
    p = min(max(request_kw, -max_dis), max_chg)
    net = supply_kw - load_kw
    if net > p:  # heat left over after the requested storage power: store what fits, dump the rest
        p = min(max_chg, net)
    purchase = max(0.0, p - net)
    dump = max(0.0, net - p)
    return p, purchase, dump


# ------------------------------------------------------------------------------------ profiles
_PROFILE_CACHE: dict[Any, Profile] = {}


def resolve_profile(profile_path: str | os.PathLike | Profile | None = None, synthetic_seed: int = 0) -> Profile:
    """The profile an env uses: a Profile as is; ``"synthetic"`` → the synthetic year; a path → that CSV;
    None → ``$SERL_ROS_MEMG_CSV`` if set and non-empty, else the synthetic year. Loaded files are cached
    (by path, size and modification time)."""
    if isinstance(profile_path, Profile):
        return profile_path
    if profile_path is None:
        profile_path = os.environ.get(PROFILE_ENV_VAR, "").strip() or "synthetic"
    if str(profile_path) == "synthetic":
        key: Any = ("synthetic", int(synthetic_seed))
        if key not in _PROFILE_CACHE:
            _PROFILE_CACHE[key] = synthetic_year(int(synthetic_seed))
        return _PROFILE_CACHE[key]
    p = Path(profile_path).expanduser().resolve()
    try:
        st = p.stat()
    except OSError as e:
        raise ProfileError(f"profile '{profile_path}': cannot be read ({e.strerror or e})") from None
    key = (str(p), st.st_size, st.st_mtime_ns)
    if key not in _PROFILE_CACHE:
        _PROFILE_CACHE[key] = load_profile(p)
    return _PROFILE_CACHE[key]


# ------------------------------------------------------------------------------------ the environment
class MEMGEnv(gym.Env):
    """Low-carbon multi-energy microgrid, one day per episode (see the module docstring and docs/memg.md).

    Args:
        profile_path: None (``$SERL_ROS_MEMG_CSV`` or the synthetic year), a CSV path, ``"synthetic"``, or a
            :class:`Profile`.
        mode: ``"train"`` (random training day per reset) or ``"test"`` (test days in order).
        synthetic_seed: seed of the synthetic year when one is used.

    The first hour of every day starts from SoC 0.5 (both stores) and from CHP and boiler outputs of 0
    (units cold), so the ramp limits allow at most 60 kWe of CHP and 90 kWth of boiler in hour 0.
    """

    metadata = {"render_modes": []}

    def __init__(self, profile_path: str | os.PathLike | Profile | None = None, mode: str = "train", synthetic_seed: int = 0):
        if mode not in ("train", "test"):
            raise ValueError(f"MEMGEnv: mode must be 'train' or 'test', got {mode!r}")
        self.profile = resolve_profile(profile_path, synthetic_seed)
        self.mode = mode
        self.synthetic = bool(self.profile.synthetic)
        self.days = self.profile.train_days if mode == "train" else self.profile.test_days
        self.observation_space = spaces.Box(0.0, 1.0, shape=(7,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(5,), dtype=np.float32)
        self._next_test = 0
        self._day = -1
        self._t = HOURS  # no episode running until reset()
        self._soc_e = self._soc_h = SOC_START
        self._prev_chp = self._prev_gb = 0.0

    # ---------------------------------------------------------------- helpers
    def _obs(self) -> np.ndarray:
        h = min(self._t, HOURS - 1)  # the terminal observation repeats hour 23's data with t/24 = 1
        prof, d = self.profile, self._day
        return np.array(
            [
                self._soc_e,
                self._soc_h,
                _PRICE_NORM.scale(IMPORT_PRICE[h]),
                prof.norm_elec.scale(prof.elec[d, h]),
                prof.norm_heat.scale(prof.heat[d, h]),
                prof.norm_pv.scale(prof.pv[d, h]),
                self._t / HOURS,
            ],
            dtype=np.float32,
        )

    @property
    def day(self) -> int:
        """Index (into ``profile.dates``) of the current day; -1 before the first reset."""
        return self._day

    # ---------------------------------------------------------------- gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        n = len(self.days)
        if options and options.get("day") is not None:
            k = options["day"]
            if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < n:
                raise ValueError(f"MEMGEnv.reset: options['day'] must be an int in [0, {n}) ({self.mode} days), got {k!r}")
            k = int(k)
        elif self.mode == "train":
            k = int(self.np_random.integers(n))
        else:
            k = self._next_test % n
        if self.mode == "test":
            self._next_test = (k + 1) % n
        self._day = int(self.days[k])
        self._t = 0
        self._soc_e = self._soc_h = SOC_START
        self._prev_chp = self._prev_gb = 0.0
        info = {
            "mode": self.mode,
            "day_index": k,
            "day": self._day,
            "date": self.profile.dates[self._day].isoformat(),
            "synthetic": self.synthetic,
        }
        return self._obs(), info

    def step(self, action):
        if self._t >= HOURS:
            raise RuntimeError("MEMGEnv.step: the day is over (or never started); call reset() first")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (5,):
            raise ValueError(f"MEMGEnv.step: expected an action of 5 values, got shape {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"MEMGEnv.step: the action has non-finite values: {a.tolist()}")
        u1, u2, u3, u4, u5 = ((min(1.0, max(-1.0, float(v))) + 1.0) / 2.0 for v in a)
        h, d = self._t, self._day
        prof = self.profile
        elec_load = float(prof.elec[d, h])
        heat_load = float(prof.heat[d, h])
        pv_avail = float(prof.pv[d, h])
        price = IMPORT_PRICE[h]

        # devices
        p_chp = chp_output(CHP_MAX * u1, self._prev_chp)
        h_chp = CHP_HEAT_RATIO * p_chp
        h_gb = boiler_output(GB_MAX * u2, self._prev_gb)
        pv_used = pv_avail * u5
        max_dis, max_chg = storage_limits(self._soc_e)
        p_es = min(max((2.0 * u3 - 1.0) * STORAGE_POWER, -max_dis), max_chg)
        # electric balance, closed by the grid: load + P_es = P_CHP + PV_used + import - export
        grid = elec_load + p_es - p_chp - pv_used
        grid_import, grid_export = max(0.0, grid), max(0.0, -grid)
        # heat balance: load + P_ts + dump = H_CHP + H_GB + purchase
        p_ts, heat_purchase, heat_dump = heat_balance(h_chp + h_gb, heat_load, (2.0 * u4 - 1.0) * STORAGE_POWER, self._soc_h)

        # costs ($)
        c_chp = chp_cost(p_chp)
        c_gb = boiler_cost(h_gb)
        c_storage = STORAGE_OM * (abs(p_es) + abs(p_ts))
        c_pv = PV_OM * pv_used
        c_grid = price * grid_import - EXPORT_RATIO * price * grid_export
        c_heat = HEAT_PRICE * heat_purchase
        e = emission(grid_import, heat_purchase, h_chp, h_gb)
        q = free_quota(h_chp, h_gb)
        x = e - q
        c_carbon = carbon_cost(x)
        g = green_certificate(pv_used, p_chp)
        cost = c_chp + c_gb + c_storage + c_pv + c_grid + c_heat + c_carbon - g

        soc_e0, soc_h0 = self._soc_e, self._soc_h
        self._soc_e = storage_soc_after(soc_e0, p_es)
        self._soc_h = storage_soc_after(soc_h0, p_ts)
        self._prev_chp, self._prev_gb = p_chp, h_gb
        self._t += 1
        terminated = self._t >= HOURS
        info = {
            "cost": cost,
            "emission": e,
            "hour": h,
            "day": d,
            "synthetic": self.synthetic,
            "elec_load": elec_load,
            "heat_load": heat_load,
            "pv_available": pv_avail,
            "pv_used": pv_used,
            "price": price,
            "p_chp": p_chp,
            "h_chp": h_chp,
            "h_gb": h_gb,
            "p_es": p_es,
            "p_ts": p_ts,
            "soc_e": self._soc_e,
            "soc_h": self._soc_h,
            "grid_import": grid_import,
            "grid_export": grid_export,
            "heat_purchase": heat_purchase,
            "heat_dump": heat_dump,
            "free_quota": q,
            "carbon_x": x,
            "cost_chp": c_chp,
            "cost_boiler": c_gb,
            "cost_storage_om": c_storage,
            "cost_pv_om": c_pv,
            "cost_grid": c_grid,
            "cost_heat": c_heat,
            "carbon_cost": c_carbon,
            "certificate_revenue": g,
        }
        return self._obs(), -cost, terminated, False, info


def register() -> None:
    """Registers ``serl_ros/MEMG-v0`` (24-step episodes) with gymnasium, once."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="serl_ros.core.memg:MEMGEnv", max_episode_steps=HOURS)


register()

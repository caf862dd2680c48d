"""Hourly profiles of the multi-energy microgrid (MEMG) task: a year of electric load, PV and heat load.

A profile is one year of hourly rows in the CSV schema ``date,hour,GC,GG,Heat`` (kW; GC = electric load,
GG = PV generation, Heat = heat load), the schema of the task's public data file
``concate_year.csv`` (1-Jul-2010 … 30-Jun-2011, see docs/memg.md). Users bring their own year in the same
schema: :func:`load_profile` validates it and refuses anything it cannot use with a :class:`ProfileError`
that names the row and column. With no file, :func:`synthetic_year` builds a documented, seeded synthetic
year with realistic daily and seasonal shapes; such a profile has ``synthetic=True`` and every result
computed on it must say so.

Split (paper, Section IV-E): in each calendar month the first 20 days are training days and the rest are
test days — 240 training and 125 test days on a 365-day year (126 test days on a 366-day year).
Normalisation statistics (min and max of electric load, heat load and PV) come from the training days only.

This module is part of ``serl_ros.core`` and never imports rclpy.
"""

from __future__ import annotations

import csv
import datetime as dt
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "COLUMNS",
    "HOURS",
    "TRAIN_DAYS_PER_MONTH",
    "Profile",
    "ProfileError",
    "load_profile",
    "synthetic_year",
    "write_profile",
]

#: The CSV columns a profile file must have (any order; extra columns are ignored).
COLUMNS: tuple[str, ...] = ("date", "hour", "GC", "GG", "Heat")
#: Hours per day (one episode).
HOURS = 24
#: The first this-many days of each calendar month are training days, the rest test days.
TRAIN_DAYS_PER_MONTH = 20
#: Accepted date formats of the ``date`` column, tried in order ("1-Jul-10" is the shared file's).
DATE_FORMATS: tuple[str, ...] = ("%d-%b-%y", "%d-%b-%Y", "%Y-%m-%d", "%d/%m/%Y")
_VALUE_COLUMNS = ("GC", "GG", "Heat")


class ProfileError(ValueError):
    """A profile file that cannot be used; the message names the file, the row and the column."""


@dataclass(frozen=True)
class MinMax:
    """Min-max normalisation bounds of one quantity (from the training days)."""

    lo: float
    hi: float

    def scale(self, v: float) -> float:
        """(v - lo) / (hi - lo), clipped to [0, 1] (0 when hi == lo)."""
        span = self.hi - self.lo
        if span <= 0.0:
            return 0.0
        x = (v - self.lo) / span
        return 0.0 if x < 0.0 else 1.0 if x > 1.0 else x


@dataclass(frozen=True)
class Profile:
    """One year of hourly profiles, split into training and test days.

    Attributes:
        dates: the calendar date of each day (length D).
        elec: electric load GC, kW, shape (D, 24).
        pv: PV generation GG, kW, shape (D, 24).
        heat: heat load, kW, shape (D, 24).
        source: the file it was read from, or ``"synthetic(seed=N)"``.
        synthetic: True for :func:`synthetic_year` profiles; results on them must be labelled synthetic.
        train_days / test_days: day indices (into ``dates``) of the split, in calendar order.
        norm_elec / norm_heat / norm_pv: min-max bounds over the training days.
    """

    dates: tuple[dt.date, ...]
    elec: np.ndarray
    pv: np.ndarray
    heat: np.ndarray
    source: str
    synthetic: bool
    train_days: np.ndarray = field(init=False)
    test_days: np.ndarray = field(init=False)
    norm_elec: MinMax = field(init=False)
    norm_heat: MinMax = field(init=False)
    norm_pv: MinMax = field(init=False)

    def __post_init__(self) -> None:
        d = len(self.dates)
        for name in ("elec", "pv", "heat"):
            arr = np.ascontiguousarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (d, HOURS):
                raise ProfileError(f"profile {self.source}: {name} has shape {arr.shape}, expected ({d}, {HOURS})")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        is_train = np.array([day.day <= TRAIN_DAYS_PER_MONTH for day in self.dates], dtype=bool)
        train = np.flatnonzero(is_train)
        test = np.flatnonzero(~is_train)
        if len(train) == 0 or len(test) == 0:
            raise ProfileError(f"profile {self.source}: the split leaves {len(train)} training and {len(test)} test days")
        object.__setattr__(self, "train_days", train)
        object.__setattr__(self, "test_days", test)
        for name, arr in (("norm_elec", self.elec), ("norm_heat", self.heat), ("norm_pv", self.pv)):
            tr = arr[train]
            object.__setattr__(self, name, MinMax(float(tr.min()), float(tr.max())))

    @property
    def n_days(self) -> int:
        return len(self.dates)

    @property
    def label(self) -> str:
        """How results on this profile are labelled: the file, or "synthetic(seed=N): SYNTHETIC profile, ..."."""
        if self.synthetic:
            return f"{self.source}: SYNTHETIC profile, not measured data"
        return str(self.source)


# ---------------------------------------------------------------------------------------------- loading
def _parse_date(text: str) -> dt.date | None:
    for fmt in DATE_FORMATS:
        try:
            return dt.datetime.strptime(text, fmt).date()
        except ValueError:
            continue
    return None


def load_profile(path: str | os.PathLike) -> Profile:
    """Reads and validates a year of hourly profiles in the schema ``date,hour,GC,GG,Heat``.

    Rules (each violation raises :class:`ProfileError` naming the file, row and column; "row N" counts
    data rows from 1, "line" is the line of the file, the header being line 1):

    * the header has the columns ``date, hour, GC, GG, Heat`` (any order, extra columns ignored);
    * 8,760 or 8,784 data rows: 24 hourly rows per day, 365 or 366 days (blank lines are ignored);
    * ``hour`` is 0, 1, …, 23 within each day, in order; ``date`` is one of :data:`DATE_FORMATS`
      (e.g. ``1-Jul-10``), the same on the 24 rows of a day, and consecutive days are consecutive dates;
    * GC, GG and Heat are finite, non-negative numbers (kW).
    """
    p = Path(path)
    try:
        f = p.open(newline="", encoding="utf-8-sig")
    except OSError as e:
        raise ProfileError(f"profile '{p}': cannot be read ({e.strerror or e})") from None
    with f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            raise ProfileError(f"profile '{p}': the file is empty; expected a header line {','.join(COLUMNS)}")
        names = [h.strip() for h in header]
        missing = [c for c in COLUMNS if c not in names]
        if missing:
            raise ProfileError(
                f"profile '{p}': row 0 (line 1, the header) is missing column(s) "
                f"{', '.join(repr(c) for c in missing)}; expected the columns {','.join(COLUMNS)}, found {','.join(names)}"
            )
        idx = {c: names.index(c) for c in COLUMNS}
        rows: list[tuple[int, list[str]]] = []
        for line_no, rec in enumerate(reader, start=2):
            if not rec or all(not v.strip() for v in rec):
                continue
            rows.append((line_no, rec))
    n = len(rows)
    if n not in (365 * HOURS, 366 * HOURS):
        days, rest = divmod(n, HOURS)
        what = f"{days} days and {rest} hours" if rest else f"{days} days"
        raise ProfileError(
            f"profile '{p}': has {n} data rows ({what}); a profile is one year of hourly rows, "
            f"{365 * HOURS} (365 days x 24 h) or {366 * HOURS} (366 days x 24 h)"
        )

    values = np.empty((n, 3), dtype=np.float64)
    dates: list[dt.date] = []
    date_cache: dict[str, dt.date | None] = {}
    for r, (line_no, rec) in enumerate(rows):
        where = f"profile '{p}': row {r + 1} (line {line_no})"

        def cell(col: str) -> str:
            i = idx[col]
            if i >= len(rec) or not rec[i].strip():
                raise ProfileError(f"{where}, column '{col}': the value is missing")
            return rec[i].strip()

        hour_text = cell("hour")
        want_hour = r % HOURS
        try:
            hour_f = float(hour_text)
        except ValueError:
            raise ProfileError(f"{where}, column 'hour': {hour_text!r} is not a number") from None
        if hour_f != want_hour:
            raise ProfileError(
                f"{where}, column 'hour': found {hour_text!r}, expected {want_hour} "
                "(each day is 24 consecutive rows with hours 0..23)"
            )
        date_text = cell("date")
        if date_text not in date_cache:
            date_cache[date_text] = _parse_date(date_text)
        day = date_cache[date_text]
        if day is None:
            raise ProfileError(
                f"{where}, column 'date': {date_text!r} is not a date in one of the formats "
                f"{', '.join(DATE_FORMATS)} (e.g. 1-Jul-10)"
            )
        if want_hour == 0:
            if dates and day != dates[-1] + dt.timedelta(days=1):
                raise ProfileError(
                    f"{where}, column 'date': {date_text!r} does not follow {dates[-1].isoformat()}; "
                    "days must be consecutive"
                )
            dates.append(day)
        elif day != dates[-1]:
            raise ProfileError(
                f"{where}, column 'date': {date_text!r} differs from the date of hour 0 of this day "
                f"({dates[-1].isoformat()})"
            )
        for j, col in enumerate(_VALUE_COLUMNS):
            text = cell(col)
            try:
                v = float(text)
            except ValueError:
                raise ProfileError(f"{where}, column '{col}': {text!r} is not a number") from None
            if not math.isfinite(v):
                raise ProfileError(f"{where}, column '{col}': {text!r} is not a finite number")
            if v < 0.0:
                raise ProfileError(f"{where}, column '{col}': {text!r} is negative; loads and PV are >= 0 kW")
            values[r, j] = v
    d = len(dates)
    return Profile(
        dates=tuple(dates),
        elec=values[:, 0].reshape(d, HOURS),
        pv=values[:, 1].reshape(d, HOURS),
        heat=values[:, 2].reshape(d, HOURS),
        source=str(p),
        synthetic=False,
    )


# ---------------------------------------------------------------------------------------------- synthetic
#: Typical weekday electric-load shape of the synthetic year (kW, hours 0..23): a night trough, a morning
#: bump at 7-8 h, a midday plateau and the evening peak at 18 h, like an aggregate of ~300 homes.
SYNTH_ELEC_SHAPE: tuple[float, ...] = (
    145, 125, 120, 120, 120, 135, 180, 215, 215, 200, 190, 190,
    200, 200, 195, 205, 245, 320, 350, 330, 315, 285, 240, 180,
)  # fmt: skip
SYNTH_ELEC_MEAN = 209.0  # kW, annual mean of the electric load
SYNTH_PV_PEAK = 400.0  # kW, annual maximum of PV (a clear summer noon)
SYNTH_HEAT_MEAN = 300.0  # kW, annual mean of the heat load


def synthetic_year(seed: int = 0, start: dt.date = dt.date(2010, 7, 1), days: int = 365) -> Profile:
    """A seeded synthetic year, used when no profile file is given (results on it are labelled synthetic).

    Southern-hemisphere calendar like the task's data (1-Jul-2010 … 30-Jun-2011 by default; winter is
    July). With ``w = cos(2π (doy − 182) / 365.25)`` the season (+1 midwinter, −1 midsummer):

    * **Electric load**: :data:`SYNTH_ELEC_SHAPE` × seasonal factor ``0.85 + 0.095 w + 0.275 w²`` (winter
      heating and summer cooling peaks, spring/autumn trough) × a day factor ``exp(N(0, 0.08²))``
      × an hour factor ``exp(N(0, 0.05²))``, then scaled so the annual mean is exactly 209 kW.
    * **PV**: a clear-sky bell ``sin(π (t − sunrise) / daylength)^1.2`` on the hour midpoints t = h + ½,
      solar noon 12:00, day length ``12.2 − 2.2 w`` hours, amplitude ``1 − 0.2 w``; times a daily
      clearness ``0.15 + 0.85 · Beta(3, 1.2)`` and an hour factor ``1 + N(0, 0.07²)`` (≥ 0); then scaled so
      the annual maximum is exactly 400 kW (near noon on a clear summer day). Zero at night.
    * **Heat load**: ``1 + 0.42 w`` seasonally (about 180 kW midsummer, 430 kW midwinter) × a daily shape
      ``1 + 0.12 cos(2π (t − 6) / 24)`` (morning high, late-afternoon low) × a day factor
      ``exp(N(0, 0.05²))`` × an hour factor ``exp(N(0, 0.02²))``, scaled to an annual mean of 300 kW.

    Args:
        seed: seed of the numpy Generator drawing the noise; the same seed gives the same year.
        start: the first date; ``days`` consecutive days follow.
        days: 365 or 366.
    """
    if days not in (365, 366):
        raise ValueError(f"synthetic_year: days must be 365 or 366, got {days}")
    rng = np.random.default_rng(seed)
    dates = tuple(start + dt.timedelta(days=i) for i in range(days))
    doy = np.array([d.timetuple().tm_yday for d in dates], dtype=np.float64)
    w = np.cos(2 * np.pi * (doy - 182.0) / 365.25)[:, None]  # (D, 1)
    t = np.arange(HOURS, dtype=np.float64)[None, :] + 0.5  # hour midpoints

    shape = np.asarray(SYNTH_ELEC_SHAPE, dtype=np.float64)[None, :]
    elec = shape * (0.85 + 0.095 * w + 0.275 * w**2)
    elec = elec * np.exp(rng.normal(0.0, 0.08, size=(days, 1))) * np.exp(rng.normal(0.0, 0.05, size=(days, HOURS)))
    elec *= SYNTH_ELEC_MEAN / elec.mean()

    daylen = 12.2 - 2.2 * w
    sunrise = 12.0 - daylen / 2.0
    phase = (t - sunrise) / daylen
    bell = np.where((phase > 0) & (phase < 1), np.sin(np.pi * np.clip(phase, 0, 1)), 0.0) ** 1.2
    clear = 0.15 + 0.85 * rng.beta(3.0, 1.2, size=(days, 1))
    pv = bell * (1.0 - 0.2 * w) * clear * np.maximum(0.0, 1.0 + rng.normal(0.0, 0.07, size=(days, HOURS)))
    pv *= SYNTH_PV_PEAK / pv.max()

    heat = (1.0 + 0.42 * w) * (1.0 + 0.12 * np.cos(2 * np.pi * (t - 6.0) / HOURS))
    heat = heat * np.exp(rng.normal(0.0, 0.05, size=(days, 1))) * np.exp(rng.normal(0.0, 0.02, size=(days, HOURS)))
    heat *= SYNTH_HEAT_MEAN / heat.mean()

    return Profile(dates=dates, elec=elec, pv=pv, heat=heat, source=f"synthetic(seed={seed})", synthetic=True)


def write_profile(profile: Profile, path: str | os.PathLike) -> None:
    """Writes ``profile`` as a CSV in the schema ``date,hour,GC,GG,Heat`` (dates like ``1-Jul-10``), e.g. to
    export the synthetic year as a template for one's own data."""
    with Path(path).open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for i, day in enumerate(profile.dates):
            date_text = f"{day.day}-{day.strftime('%b')}-{day.strftime('%y')}"
            for h in range(HOURS):
                w.writerow([date_text, h, f"{profile.elec[i, h]:.3f}", f"{profile.pv[i, h]:.3f}", f"{profile.heat[i, h]:.3f}"])

"""Measured data: records (`t,w` CSV) and campaigns (a JSON manifest of records).

A **record** is a CSV with the columns `t,w` in s and m; extra columns (a voltage, say) are
kept in `Record.extra`. A **campaign** is a JSON manifest

```json
{"name": "flume-2023", "records": [{"file": "u0630.csv", "U": 0.63, "rho_f": 1000.0}, ...]}
```

with paths relative to the manifest. Loading validates each record and names the file and
the row of the first problem. Nothing is dropped silently: a bad value is an error, and
uneven sampling is resampled only when asked (`resample=True`).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import os
from typing import ClassVar

import numpy as np

from ._channels import is_channel, parse_channel, validate_channel
from ._coefficient import Coefficient
from ._inputs import read_json, read_text
from ._jsonio import write_csv, write_json
from ._model import Fluid
from ._spectra import dominant_harmonic, steady_part

__all__ = ["Record", "Campaign", "load_record", "load_campaign", "validate_record"]

MIN_PERIODS = 10
MM_THRESHOLD_M = 0.1  # no tip of a ~0.1 m cantilever moves 10 cm: such values are millimetres


@dataclasses.dataclass(frozen=True)
class Record:
    """One tip-displacement record at one flow speed.

    **Fields:** `t` (s), `w` (m), `U` (m/s), `rho_f` (kg/m^3, or None for the model's),
    `name`, `extra` (dict of other columns), `discard` (fraction of the record treated as
    transient, 0 for a record that is steady throughout), `filled_fraction` (share of the
    samples that resampling filled across gaps, [`load_record`][]).

    **Channels** (`feh_jax._channels`): `channels` {name: samples} of the other measured
    channels (`V` in V, `w@x` in m, `a_vi` in m/s^2; `w` may then be None), `noise`
    {channel: standard deviation of its measurement noise, in its unit} where known, `R`
    the load during the record (ohm; inf: open circuit; None: the model's), and `fit` the
    channels to fit (None: every channel present).

    Building one runs the checks of [`validate_record`][] (without resampling): a record
    in millimetres, with a string U or too few periods is refused however it was made.
    """

    t: np.ndarray
    w: np.ndarray
    U: float
    rho_f: float | None = None
    name: str = "record"
    extra: dict = dataclasses.field(default_factory=dict)
    discard: float = 0.0
    filled_fraction: float = 0.0
    channels: dict = dataclasses.field(default_factory=dict)
    noise: dict = dataclasses.field(default_factory=dict)
    R: float | None = None
    fit: tuple | None = None
    # A measured speed beyond 1 km/s is a wrong unit (mm/s), refused at load.
    meta: ClassVar[dict] = {"U": Coefficient(sign=1, positive=True, limits=(0.0, 1e3), unit="m/s")}

    def __post_init__(self):
        if self.w is None:  # a record of other channels only (a voltage, say)
            t = _channel_times(self.name, self.t, self.channels)
        else:
            t, w = validate_record(self.t, self.w, where=self.name, U=self.U, discard=self.discard)
            object.__setattr__(self, "w", w)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "U", _speed(self.name, self.U))
        if self.channels or self.noise or self.R is not None or self.fit is not None:
            _check_channels(self)

    @property
    def measured(self) -> tuple:
        """The channels the record holds (`w` first when present)."""
        return (("w",) if self.w is not None else ()) + tuple(self.channels)

    def channel(self, name: str) -> np.ndarray:
        """The samples of channel `name`."""
        if name == "w" and self.w is not None:
            return self.w
        if name not in self.channels:
            raise ValueError(f"{self.name}: no channel {name!r}; it holds {list(self.measured)}")
        return self.channels[name]

    @property
    def fs(self) -> float:
        return (len(self.t) - 1) / (self.t[-1] - self.t[0])

    def steady(self):
        if self.w is None:
            raise ValueError(
                f"{self.name}: the record holds no tip displacement w (channels "
                f"{list(self.measured)}); this reads w only"
            )
        return steady_part(self.t, self.w, self.discard)

    def harmonic(self) -> dict:
        """The fitted fundamental of the steady part ([`feh_jax.dominant_harmonic`][])."""
        return dominant_harmonic(*self.steady())


@dataclasses.dataclass(frozen=True)
class Campaign:
    """A named list of [`Record`][]s."""

    name: str
    records: tuple[Record, ...]

    def __post_init__(self):
        if not self.records:
            raise ValueError(f"campaign {self.name!r} has no records")

    @property
    def U(self):
        return np.array([r.U for r in self.records])

    def __len__(self):
        return len(self.records)


def as_campaign(where: str, campaign, table=None) -> Campaign:
    """`campaign` as a [`Campaign`][] (one [`Record`][] becomes a campaign of one), each
    record's speed checked against the force `table` when one is given
    ([`ForceTable.check_speed`][feh_jax.ForceTable.check_speed]).

    **Raises:** `TypeError` for anything else; `ValueError` for a speed far outside the
    table (a speed in cm/s, most likely)."""
    if isinstance(campaign, Record):
        campaign = Campaign(name=campaign.name, records=(campaign,))
    if not isinstance(campaign, Campaign):
        raise TypeError(
            f"{where}: campaign must be a Campaign or a Record, got {type(campaign).__name__}"
        )
    for r in campaign.records if table is not None else ():
        table.check_speed(f"{where}: record '{r.name}'", r.U)
    return campaign


def _speed(where, U):
    """U as a float (m/s), or a clear error for a missing, non-numeric or non-positive one."""
    if U is None:
        raise ValueError(f"{where}: missing flow speed U (m/s)")
    got = f"the string {U!r}" if isinstance(U, str) else repr(U)
    if isinstance(U, str | bytes | bool) or np.ndim(U) != 0:
        raise ValueError(f"{where}: U must be a number in m/s (e.g. 0.63), got {got}")
    try:
        U = float(U)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: U must be a number in m/s (e.g. 0.63), got {got}") from None
    if not (np.isfinite(U) and U > 0):
        raise ValueError(f"{where}: U must be > 0 m/s, got {U}")
    return Record.meta["U"].check_limits(f"{where}: U", float(U))


def _channel_times(where, t, channels) -> np.ndarray:
    """The times of a record without `w`: 1-D, increasing, evenly sampled, with at least
    one channel of at least `MIN_PERIODS` periods."""
    t = np.asarray(t, dtype=float)
    if not channels:
        raise ValueError(f"{where}: the record holds no channel; give w, V, w@<x> or a_vi")
    if t.ndim != 1 or len(t) < 16 or not np.all(np.isfinite(t)):
        raise ValueError(f"{where}: t must be 1-D, finite, with at least 16 samples")
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.nonzero(dt <= 0)[0][0])
        raise ValueError(f"{where}, row {k + 3}: time does not increase (t = {t[k + 1]})")
    dev = np.abs(dt - np.median(dt)) / np.median(dt)
    if dev.max() > 1e-3:
        k = int(np.argmax(dev))
        raise ValueError(f"{where}, row {k + 3}: uneven sampling ({dev[k]:.1%} off the median)")
    return t


def _check_channels(rec: Record):
    """The channel fields of a [`Record`][]: known names, valid samples, noise levels > 0,
    a load > 0 (inf: open circuit), `fit` among the channels held."""
    where = rec.name
    chans = {}
    for name, v in rec.channels.items():
        if name == "w":
            raise ValueError(f"{where}: w is the record's own field, not one of its channels")
        if rec.w is not None and name not in (rec.fit or ()):  # checked if fitted
            chans[name] = np.asarray(v, dtype=float)
            continue
        chans[name] = validate_channel(rec.t, name, v, where)
    object.__setattr__(rec, "channels", chans)
    for name, v in chans.items():
        if rec.w is None:  # with w, a channel's cycle is checked when it is fitted
            ts, vs = steady_part(rec.t, v, rec.discard)
            f = dominant_harmonic(ts, vs)["frequency_Hz"]
            if not f * (ts[-1] - ts[0]) >= MIN_PERIODS:
                raise ValueError(
                    f"{where}: column {name}: the steady part holds "
                    f"{f * (ts[-1] - ts[0]):.1f} periods; at least {MIN_PERIODS} are needed"
                )
    for name, s in rec.noise.items():
        if name not in rec.measured:
            raise ValueError(f"{where}: noise given for {name!r}, a channel the record lacks")
        if s is not None and not (isinstance(s, int | float) and np.isfinite(s) and s > 0):
            raise ValueError(f"{where}: the noise of {name} must be > 0 (or null), got {s!r}")
    if rec.R is not None and not (float(rec.R) > 0):
        raise ValueError(f"{where}: the load R must be > 0 ohm (null: open circuit), got {rec.R}")
    if rec.fit is not None:
        for name in rec.fit:
            if name not in rec.measured:
                raise ValueError(
                    f"{where}: channel {name!r} is to be fitted but the record holds "
                    f"{list(rec.measured)}"
                )


def validate_record(
    t,
    w,
    where="record",
    U=None,
    sampling_tol=1e-3,
    resample=False,
    discard=0.0,
    max_gap=3,
    L=None,
):
    """Check a record and return `(t, w)`, resampled onto a uniform grid if asked.

    **Arguments:** `max_gap`, the longest gap (missing samples) that `resample` bridges
    by linear interpolation; `L` (m), the beam length, sharpens the unit check (no tip moves
    farther than L; without it, 0.1 m).

    **Raises:** `ValueError` naming `where` and the row for: non-finite values, times that go
    backwards or repeat, uneven sampling beyond `sampling_tol` (relative, unless
    `resample`), a gap longer than `max_gap` samples, values that look like millimetres or
    normalised by L, a missing, non-numeric or non-positive `U`, a `w` that does not vary,
    and a steady part shorter than 10 periods.
    """
    return _validate(t, w, where, U, sampling_tol, resample, discard, max_gap, L)[:2]


def _validate(t, w, where, U, sampling_tol, resample, discard, max_gap, L):
    """[`validate_record`][], also returning the filled fraction."""
    U = _speed(where, U)
    t = np.asarray(t, dtype=float)
    w = np.asarray(w, dtype=float)
    if t.ndim != 1 or t.shape != w.shape:
        raise ValueError(f"{where}: t and w must be 1-D of equal length, got {t.shape}, {w.shape}")
    if len(t) < 16:
        raise ValueError(f"{where}: only {len(t)} samples")
    for name, v in (("t", t), ("w", w)):
        bad = np.nonzero(~np.isfinite(v))[0]
        if len(bad):
            raise ValueError(f"{where}, row {bad[0] + 2}: non-finite {name} = {v[bad[0]]}")
    if np.ptp(w) <= 1e-15:  # all zeros fails later inside LAPACK ("SVD did not converge")
        raise ValueError(
            f"{where}: w does not vary (every sample is {w[0]:g} m): the record holds no "
            f"motion; check that the column is the tip displacement and the sensor was on"
        )
    dt = np.diff(t)
    bad = np.nonzero(dt <= 0)[0]
    if len(bad):
        k = bad[0]
        kind = "repeats" if dt[k] == 0 else "goes backwards"
        raise ValueError(f"{where}, row {k + 3}: time {kind} (t = {t[k + 1]} after {t[k]})")
    med = np.median(dt)
    dev = np.abs(dt - med) / med
    if dev.max() > sampling_tol:
        k = int(np.argmax(dev))
        if not resample:
            raise ValueError(
                f"{where}, row {k + 3}: uneven sampling (step {dt[k]:.6g} s against the median "
                f"{med:.6g} s, {dev[k]:.1%} off; tolerance {sampling_tol:.1%}); pass "
                f"resample=True (CLI: --resample) to interpolate onto a uniform grid"
            )
        # A step of k median steps leaves k - 1 samples missing; interpolating a long gap
        # invents a straight line where the tip oscillated.
        missing = np.rint(dt / med) - 1
        k = int(np.argmax(missing))
        if missing[k] > max_gap:
            raise ValueError(
                f"{where}, row {k + 3}: a gap of {dt[k]:.4g} s ({int(missing[k])} missing "
                f"samples at t = {t[k]:.6g} s) is longer than the {max_gap} samples resampling "
                f"may bridge; cut the record there, or allow it with max_gap (CLI: --max-gap)"
            )
        tu = t[0] + med * np.arange(int(np.floor((t[-1] - t[0]) / med)) + 1)
        # Filled: uniform samples farther than half a step from every measured one.
        j = np.clip(np.searchsorted(t, tu, side="right") - 1, 0, len(dt) - 1)
        near = np.minimum(np.abs(tu - t[j]), np.abs(t[j + 1] - tu))
        filled = float(np.mean(near > 0.5 * med))
        w = np.interp(tu, t, w)
        t = tu
    else:
        filled = 0.0
    amax = np.abs(w).max()
    limit = MM_THRESHOLD_M if L is None else float(L)
    if amax > limit:
        amp = 0.5 * (w.max() - w.min())
        against = (
            f"against a beam of {float(L):.4g} m"
            if L is not None
            else f"more than the {MM_THRESHOLD_M} m no tip of a ~0.1-m cantilever moves"
        )
        raise ValueError(
            f"{where}: w has an amplitude of {amp:.4g} (|w| up to {amax:.4g}), {against}; w "
            f"must be the tip displacement in metres (is it in millimetres, or divided by L?)"
        )
    ts, ws = steady_part(t, w, discard)
    f = dominant_harmonic(ts, ws)["frequency_Hz"]
    periods = f * (ts[-1] - ts[0])
    if not periods >= MIN_PERIODS:
        raise ValueError(
            f"{where}: the steady part holds {periods:.1f} periods of the {f:.3g} Hz "
            f"oscillation; at least {MIN_PERIODS} are needed to resolve the frequency"
        )
    return t, w, filled


def load_record(
    path,
    U=None,
    rho_f=None,
    name=None,
    discard=0.0,
    sampling_tol=1e-3,
    resample=False,
    max_gap=3,
    L=None,
    R=None,
    noise=None,
    fit=None,
) -> Record:
    """Read a record's CSV: `t` (s) and `w` (m) and/or other channels (`V`, `w@x`, `a_vi`,
    `feh_jax._channels`); keep extra columns, validate ([`validate_record`][]: the keyword
    arguments are its own; `R`, `noise`, `fit` are the [`Record`][]'s)."""
    path = os.fspath(path)
    reader = csv.reader(io.StringIO(read_text(path), newline=""))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise ValueError(f"{path}: empty file") from None
    chans = _channel_columns(path, header)
    cols = {h: [] for h in header}
    for k, row in enumerate(reader, start=2):
        if not row:
            continue
        if len(row) != len(header):
            raise ValueError(f"{path}, row {k}: {len(row)} values for {len(header)} columns")
        for h, v in zip(header, row, strict=True):
            try:
                cols[h].append(float(v))
            except ValueError:
                raise ValueError(f"{path}, row {k}: column {h}: not a number: {v!r}") from None
    t0 = np.asarray(cols["t"], float)
    if "w" in header:
        t, w, filled = _validate(
            cols["t"], cols["w"], path, U, sampling_tol, resample, discard, max_gap, L
        )
    else:
        t, w, filled = t0, None, 0.0
        U = _speed(path, U)
    # Resampling moved w onto a uniform grid: the other channels follow it.
    same = len(t) == len(t0) and np.array_equal(t, t0)
    channels = {h: np.asarray(cols[h]) if same else np.interp(t, t0, cols[h]) for h in chans}
    extra = {h: np.asarray(v) for h, v in cols.items() if h not in ("t", "w")}
    return Record(
        t=t,
        w=w,
        U=float(U),
        rho_f=None if rho_f is None else float(rho_f),
        name=name or os.path.splitext(os.path.basename(path))[0],
        extra=extra,
        discard=discard,
        filled_fraction=filled,
        channels=channels,
        noise=dict(noise or {}),
        R=R,
        fit=None if fit is None else tuple(fit),
    )


def _channel_columns(path, header) -> list:
    """The measured channels among the CSV's columns other than `t` and `w`. With `w`,
    other unknown columns are extra; without, every column must be a channel."""
    if "t" not in header:
        raise ValueError(f"{path}: missing column(s) ['t']; got {header}")
    rest = [h for h in header if h not in ("t", "w")]
    for h in rest:
        if h.startswith("w@") or "w" not in header:
            parse_channel(h, f"{path}: column {h}")  # a malformed point, or no w at all
    chans = [h for h in rest if is_channel(h)]
    if "w" not in header and not chans:
        raise ValueError(
            f"{path}: missing column(s) ['w'] (or another channel: V, w@<x>, a_vi); got {header}"
        )
    return chans


def _manifest_channels(where, r) -> dict:
    """The `R`, `noise` and `fit` of a manifest entry (see [`load_campaign`][])."""
    out = {}
    if "R" in r:
        R = r["R"]
        if R is not None and (isinstance(R, bool) or not isinstance(R, int | float) or R <= 0):
            raise ValueError(
                f"{where}: R must be a load > 0 in ohm, or null (open circuit), got {R!r}"
            )
        out["R"] = np.inf if R is None else float(R)
    if "channels" in r:
        ch = r["channels"]
        if isinstance(ch, list):
            ch = {c: None for c in ch}
        if not isinstance(ch, dict) or not ch:
            raise ValueError(
                f"{where}: channels must map each channel to its noise level (or null), "
                f"e.g. {{'V': 0.05}}, got {ch!r}"
            )
        for c in ch:
            parse_channel(c, f"{where}: channels")
        out["fit"] = tuple(ch)
        out["noise"] = {c: v for c, v in ch.items() if v is not None}
    return out


def load_campaign(path, **kw) -> Campaign:
    """Read a campaign manifest and its records (paths relative to the manifest).

    Each entry may also give `R`, the load (ohm; null: open circuit), and `channels`, the
    channels to fit with the standard deviation of each one's noise in its unit (null:
    estimated from the record), e.g. `{"V": 0.05, "w": null}`."""
    path = os.fspath(path)
    d = read_json(path)
    if not isinstance(d, dict) or not isinstance(d.get("records"), list) or not d["records"]:
        raise ValueError(
            f"{path}: expected {{'name': ..., 'records': [{{'file': ..., 'U': ...}}]}}"
        )
    base = os.path.dirname(os.path.abspath(path))
    recs = []
    for i, r in enumerate(d["records"]):
        where = f"{path}: records[{i}]"
        if not isinstance(r, dict) or "file" not in r:
            raise ValueError(f"{where}: each record needs a 'file'")
        file = r["file"]
        if not isinstance(file, str) or not file.strip():
            raise ValueError(f"{where}: 'file' must be the name of a t,w CSV, got {file!r}")
        if os.path.isdir(os.path.join(base, file)):
            raise ValueError(f"{where}: 'file' {file!r} is a folder, not a t,w CSV")
        if "U" not in r:
            raise ValueError(f"{where} ({r['file']}): missing flow speed 'U' (m/s)")
        rho = r.get("rho_f")
        if rho is not None and (isinstance(rho, bool) or not isinstance(rho, int | float)):
            raise ValueError(f"{where}: rho_f must be a number in kg/m^3, got {rho!r}")
        if rho is not None and not rho > 0:
            raise ValueError(f"{where}: rho_f must be > 0, got {rho!r}")
        if rho is not None:
            Fluid.meta["rho_f"].check_limits(f"{where}: rho_f", float(rho))
        disc = r.get("discard", 0.0)
        if isinstance(disc, bool) or not isinstance(disc, int | float) or not 0 <= disc < 1:
            raise ValueError(f"{where}: discard must be a number in [0, 1), got {disc!r}")
        recs.append(
            load_record(
                os.path.join(base, r["file"]),
                U=_speed(f"{where} ({r['file']})", r["U"]),
                rho_f=rho,
                name=r.get("name"),
                discard=float(disc),
                **_manifest_channels(f"{where} ({r['file']})", r),
                **kw,
            )
        )
    return Campaign(name=str(d.get("name", os.path.basename(path))), records=tuple(recs))


def save_campaign(campaign: Campaign, folder) -> str:
    """Write a campaign as CSV records plus `campaign.json`; returns the manifest path."""
    os.makedirs(folder, exist_ok=True)
    entries = []
    for k, r in enumerate(campaign.records):
        fname = f"{k:02d}_{r.name}.csv"
        own = ["w"] if r.w is not None else []
        more = [c for c in r.channels if c not in r.extra]
        names = own + more + list(r.extra)
        cols = [r.t] + [r.channel(c) for c in own + more] + [r.extra[h] for h in r.extra]
        rows = ([f"{v:.10g}" for v in row] for row in zip(*cols, strict=True))
        write_csv(os.path.join(folder, fname), ["t"] + names, rows)
        e = {"file": fname, "U": r.U, "name": r.name}
        if r.rho_f is not None:
            e["rho_f"] = r.rho_f
        if r.discard:
            e["discard"] = r.discard
        if r.R is not None:
            e["R"] = None if np.isinf(r.R) else float(r.R)
        if r.fit is not None or r.noise:
            e["channels"] = {c: r.noise.get(c) for c in (r.fit or r.measured)}
        entries.append(e)
    p = os.path.join(folder, "campaign.json")
    write_json(p, {"name": campaign.name, "records": entries})
    return p

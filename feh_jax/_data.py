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
import json
import os

import numpy as np

from ._spectra import dominant_harmonic, steady_part

__all__ = ["Record", "Campaign", "load_record", "load_campaign", "validate_record"]

MIN_PERIODS = 10
MM_THRESHOLD_M = 0.1  # no tip of a ~0.1 m cantilever moves 10 cm: such values are millimetres


@dataclasses.dataclass(frozen=True)
class Record:
    """One tip-displacement record at one flow speed.

    **Fields:** `t` (s), `w` (m), `U` (m/s), `rho_f` (kg/m^3, or None for the model's),
    `name`, `extra` (dict of other columns), `discard` (fraction of the record treated as
    transient, 0 for a record that is steady throughout).
    """

    t: np.ndarray
    w: np.ndarray
    U: float
    rho_f: float | None = None
    name: str = "record"
    extra: dict = dataclasses.field(default_factory=dict)
    discard: float = 0.0

    @property
    def fs(self) -> float:
        return (len(self.t) - 1) / (self.t[-1] - self.t[0])

    def steady(self):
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


def validate_record(t, w, where="record", U=None, sampling_tol=1e-3, resample=False, discard=0.0):
    """Check a record and return `(t, w)`, resampled onto a uniform grid if asked.

    **Raises:** `ValueError` naming `where` and the row for: non-finite values, times that go
    backwards or repeat, uneven sampling beyond `sampling_tol` (relative, unless
    `resample`), values that look like millimetres, a missing or non-positive `U`, and a
    steady part shorter than 10 periods.
    """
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
        tu = t[0] + med * np.arange(int(np.floor((t[-1] - t[0]) / med)) + 1)
        w = np.interp(tu, t, w)
        t = tu
    amax = np.abs(w).max()
    if amax > MM_THRESHOLD_M:
        raise ValueError(
            f"{where}: |w| reaches {amax:.4g}, which looks like millimetres; w must be in metres"
        )
    if U is None:
        raise ValueError(f"{where}: missing flow speed U (m/s)")
    if not (np.isfinite(U) and U > 0):
        raise ValueError(f"{where}: U must be > 0 m/s, got {U}")
    ts, ws = steady_part(t, w, discard)
    f = dominant_harmonic(ts, ws)["frequency_Hz"]
    periods = f * (ts[-1] - ts[0])
    if not periods >= MIN_PERIODS:
        raise ValueError(
            f"{where}: the steady part holds {periods:.1f} periods of the {f:.3g} Hz "
            f"oscillation; at least {MIN_PERIODS} are needed to resolve the frequency"
        )
    return t, w


def load_record(path, U=None, rho_f=None, name=None, discard=0.0, **kw) -> Record:
    """Read a `t,w` CSV (s, m), keep extra columns, validate ([`validate_record`][])."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ValueError(f"{path}: no such file")
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise ValueError(f"{path}: empty file") from None
        missing = [c for c in ("t", "w") if c not in header]
        if missing:
            raise ValueError(f"{path}: missing column(s) {missing}; got {header}")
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
    t, w = validate_record(cols["t"], cols["w"], where=path, U=U, discard=discard, **kw)
    extra = {h: np.asarray(v) for h, v in cols.items() if h not in ("t", "w")}
    return Record(
        t=t,
        w=w,
        U=float(U),
        rho_f=None if rho_f is None else float(rho_f),
        name=name or os.path.splitext(os.path.basename(path))[0],
        extra=extra,
        discard=discard,
    )


def load_campaign(path, **kw) -> Campaign:
    """Read a campaign manifest and its records (paths relative to the manifest)."""
    path = os.fspath(path)
    try:
        with open(path) as fh:
            d = json.load(fh)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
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
        if "U" not in r:
            raise ValueError(f"{where} ({r['file']}): missing flow speed 'U' (m/s)")
        rho = r.get("rho_f")
        if rho is not None and not (isinstance(rho, int | float) and rho > 0):
            raise ValueError(f"{where}: rho_f must be > 0, got {rho!r}")
        recs.append(
            load_record(
                os.path.join(base, r["file"]),
                U=r["U"],
                rho_f=rho,
                name=r.get("name"),
                discard=float(r.get("discard", 0.0)),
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
        with open(os.path.join(folder, fname), "w", newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(["t", "w"] + list(r.extra))
            cols = [r.t, r.w] + [r.extra[h] for h in r.extra]
            for row in zip(*cols, strict=True):
                wr.writerow([f"{v:.10g}" for v in row])
        e = {"file": fname, "U": r.U, "name": r.name}
        if r.rho_f is not None:
            e["rho_f"] = r.rho_f
        if r.discard:
            e["discard"] = r.discard
        entries.append(e)
    p = os.path.join(folder, "campaign.json")
    with open(p, "w") as fh:
        json.dump({"name": campaign.name, "records": entries}, fh, indent=2)
    return p

"""`params.json`: the saved form of a [`Harvester`][], in SI units.

```json
{"beam": {"L": 0.108, "b": 0.05, "h": 0.000316, "E": 2.34e11, "rho": 7171},
 "vi": {"m": 0.0038, "D": 0.016, "span": 0.05},
 "fluid": {"rho_f": 1000.0},
 "effects": {"axial_tip_force": {}, "fluid_beam_velocity": {"gamma": 0.0626},
             "fluid_beam_position": {"beta": 3.11}},
 "n_modes": 1}
```

An optional block adds the piezoelectric patch and its load (`feh_jax/_piezo.py`):
`"electrical": {"Gamma": C, "C_p": F, "x1": m, "x2": m, "R": ohm or null}`, with `null`
(or a missing `R`) the open circuit. Without it the model is the mechanical one.

Free-form top-level keys are allowed (they are ignored, e.g. `"notes"`), unless they look
like a misspelt section (`"efects"`). Inside `beam`, `vi` and `fluid` every key must be
known. Loading validates everything and raises `ValueError` naming the offending key, with
a suggestion for a typo (`beam.Lenght`: did you mean `L` (length)?), and refuses a value
outside the broad physical range its class declares (`beam.E = 1e300`: the `limits` of its
[`Coefficient`][]) and more modes than the model supports (`MAX_MODES`).
"""

from __future__ import annotations

import difflib
import os

import numpy as np

from ._beam import Beam
from ._coefficient import coefficient_info
from ._effects import make_effect
from ._inputs import read_json
from ._jsonio import write_json
from ._model import MAX_MODES, Fluid, Harvester, VibrationInducer
from ._piezo import Electrical

__all__ = ["model_from_dict", "model_to_dict", "load_params", "save_params"]

_REQUIRED = {"beam": ("L", "b", "h", "E", "rho"), "vi": ("m", "D", "span"), "fluid": ("rho_f",)}
# The admissible sign of each value is declared on the block's class (its `meta`).
_BLOCKS = {"beam": Beam, "vi": VibrationInducer, "fluid": Fluid}
# What each key means, so that a spelt-out or misspelt name ("Lenght") finds its symbol.
_MEANING = {
    "L": "length",
    "b": "width",
    "h": "thickness",
    "E": "young modulus",
    "rho": "density",
    "m": "mass",
    "D": "diameter",
    "span": "span",
    "rho_f": "fluid density",
}
_TOP = tuple(_REQUIRED) + ("effects", "n_modes")


def _suggest(key, options):
    """' ; did you mean ...?' for a misspelt key, matched on the symbols and their meanings."""
    k = key.lower()
    by_meaning = {_MEANING.get(o, o): o for o in options}
    hit = difflib.get_close_matches(k, [o.lower() for o in options], n=1, cutoff=0.6)
    if hit:
        o = next(o for o in options if o.lower() == hit[0])
    else:
        hit = difflib.get_close_matches(k, list(by_meaning), n=1, cutoff=0.6)
        o = by_meaning[hit[0]] if hit else None
    if o is None:
        return ""
    meaning = f" ({_MEANING[o]})" if o in _MEANING and _MEANING[o] != o else ""
    return f"; did you mean {o!r}{meaning}?"


def _number(where, value):
    if isinstance(value, str):  # "0.108" would pass float(); JSON numbers carry no quotes
        raise ValueError(
            f"{where} must be a number, not the string {value!r}: write it without quotes"
        )
    if isinstance(value, bool):
        raise ValueError(f"{where} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where} must be a number, got {value!r}") from None
    if not np.isfinite(v):
        raise ValueError(f"{where} must be finite, got {value!r}")
    return v


def model_from_dict(d: dict, source: str = "params") -> Harvester:
    """Build and validate a [`Harvester`][] from a params dict (SI units)."""
    if not isinstance(d, dict):
        raise ValueError(f"{source}: expected a JSON object at top level")
    for k in d:
        if k not in _TOP and difflib.get_close_matches(k.lower(), _TOP, n=1, cutoff=0.75):
            raise ValueError(f"{source}: unknown section {k!r}{_suggest(k, _TOP)}")
    vals = {}
    for section, keys in _REQUIRED.items():
        sec = d.get(section)
        if not isinstance(sec, dict):
            raise ValueError(f"{source}: missing section {section!r}")
        for k in sec:
            if k not in keys:
                raise ValueError(
                    f"{source}: unknown key {section}.{k}{_suggest(k, keys)} "
                    f"(valid in {section}: {', '.join(keys)})"
                )
        vals[section] = {}
        for k in keys:
            if k not in sec:
                raise ValueError(f"{source}: missing key {section}.{k}")
            v = _number(f"{source}: {section}.{k}", sec[k])
            info = coefficient_info(_BLOCKS[section], k)
            if info.positive and v <= 0:
                raise ValueError(f"{source}: {section}.{k} must be > 0, got {v}")
            if not info.admissible(v):
                raise ValueError(f"{source}: {section}.{k} must be >= 0, got {v}")
            vals[section][k] = info.check_limits(f"{source}: {section}.{k}", v)
    effects_d = d.get("effects", {})
    if not isinstance(effects_d, dict):
        raise ValueError(f"{source}: effects must be an object {{name: {{coefficient: value}}}}")
    effects = []
    for name, coefs in effects_d.items():
        if coefs is None:
            coefs = {}
        if not isinstance(coefs, dict):
            raise ValueError(f"{source}: effects.{name} must be an object of coefficients")
        try:
            effects.append(make_effect(name, coefs))
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None
    n_modes = d.get("n_modes", 1)
    if isinstance(n_modes, bool) or not isinstance(n_modes, int) or not 1 <= n_modes <= MAX_MODES:
        raise ValueError(
            f"{source}: n_modes must be an integer from 1 to {MAX_MODES} (the modes this "
            f"model supports), got {n_modes!r}"
        )
    model = Harvester(
        beam=Beam(**vals["beam"]),
        vi=VibrationInducer(**vals["vi"]),
        fluid=Fluid(**vals["fluid"]),
        effects=tuple(effects),
        electrical=_electrical(d.get("electrical"), source, vals["beam"]["L"]),
        n_modes=n_modes,
    )
    if "added_mass" in model.effect_names and float(model.modal().m_tip) < 0:
        raise ValueError(f"{source}: vi.m + effects.added_mass.m_a must be >= 0")
    return model


def _electrical(d, source, L):
    """The optional `electrical` block: validated [`Electrical`][] or None."""
    if d is None:
        return None
    if not isinstance(d, dict):
        raise ValueError(f"{source}: electrical must be an object {{Gamma, C_p, x1, x2, R}}")
    unknown = sorted(set(d) - {"Gamma", "C_p", "x1", "x2", "R"})
    if unknown:
        raise ValueError(f"{source}: unknown key electrical.{unknown[0]}")
    vals = {}
    for k in ("Gamma", "C_p", "x1", "x2"):
        if k not in d:
            raise ValueError(f"{source}: missing key electrical.{k}")
        vals[k] = _number(f"{source}: electrical.{k}", d[k])
    R = d.get("R")
    vals["R"] = np.inf if R is None else _number(f"{source}: electrical.R", R)
    try:
        return Electrical(**vals).check(L)
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None


def model_to_dict(model: Harvester) -> dict:
    """The params dict of a [`Harvester`][] (floats, SI units; an open circuit's R is None)."""
    f = lambda x: float(np.asarray(x))
    d = {
        "beam": {k: f(getattr(model.beam, k)) for k in ("L", "b", "h", "E", "rho")},
        "vi": {k: f(getattr(model.vi, k)) for k in ("m", "D", "span")},
        "fluid": {"rho_f": f(model.fluid.rho_f)},
        "effects": {e.name: {k: f(v) for k, v in e.values().items()} for e in model.effects},
        "n_modes": int(model.n_modes),
    }
    el = model.electrical
    if el is not None:
        d["electrical"] = {k: f(getattr(el, k)) for k in ("Gamma", "C_p", "x1", "x2")}
        d["electrical"]["R"] = None if np.isinf(f(el.R)) else f(el.R)
    return d


def load_params(path) -> Harvester:
    """Read and validate a `params.json`."""
    path = os.fspath(path)
    return model_from_dict(read_json(path), source=path)


def save_params(model: Harvester, path, extra: dict | None = None) -> None:
    """Write a `params.json` (plus optional extra top-level keys such as notes)."""
    d = model_to_dict(model)
    if extra:
        d.update(extra)
    write_json(path, d)

"""Measured channels: what a rig records, as outputs of the model.

A record holds the time `t` (s) and any of these channels:

| name    | quantity                                   | unit   | model output |
|---------|--------------------------------------------|--------|--------------|
| `w`     | tip displacement $w(L, t)$                 | m      | $\\mathbf z(L)\\cdot\\mathbf A$ |
| `V`     | voltage across the load                    | V      | the circuit's state $V$ |
| `w@x`   | displacement at $x$ (m) along the beam     | m      | $\\mathbf z(x)\\cdot\\mathbf A$ |
| `a_vi`  | acceleration of the VI (at the tip)        | m/s^2  | $\\mathbf z(L)\\cdot\\ddot{\\mathbf A}$ |

$z_i(x)$ are the cantilever mode shapes of `feh_jax._beam.mode_shape` (the same functions
whose tip values give $w$), and $\\ddot{\\mathbf A}$ is the vector field's acceleration at each
saved state (Eq. 13 with the effects and, with a patch, the coupling $-\\boldsymbol\\theta V$;
Erturk & Inman 2009, Eqs. 20-21), so `a_vi` is exact at the saved states, not a difference
quotient. `V` and a load `R` need the model's `electrical` block; `w@x` needs $0 \\le x \\le L$.

This module is the one home of the channel names, their checks and their observation
([`observe_channel`][feh_jax.observe_channel]); `feh_jax._channel_fit` fits them.
"""

from __future__ import annotations

import re
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from ._beam import cantilever_roots, mode_shape
from ._model import Harvester, vector_field

__all__ = [
    "CHANNEL_UNITS",
    "ChannelWarning",
    "parse_channel",
    "channel_unit",
    "check_channels",
    "check_record_load",
    "observe_channel",
    "channel_signal",
    "validate_channel",
    "scale_warning",
]

CHANNEL_UNITS = {"w": "m", "V": "V", "w@": "m", "a_vi": "m/s^2"}
"""The unit of each kind of channel (`w@` stands for every `w@x`)."""

_POINT = re.compile(r"^w@([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)$")
_EXPECTED = "w (m), V (V), w@<x in m> (e.g. w@0.08, m) or a_vi (m/s^2)"


class ChannelWarning(UserWarning):
    """A measured channel whose scale is far from the model's (a unit error, likely)."""


def parse_channel(name, where: str = "channel") -> tuple[str, float | None]:
    """`(kind, x)` of a channel name: `("w", None)`, `("V", None)`, `("a_vi", None)` or
    `("w@", x)` with `x` (m) the point of `w@x`.

    **Raises:** `ValueError` naming `where` for an unknown name."""
    if not isinstance(name, str):
        raise ValueError(f"{where}: a channel name must be a string, got {name!r}")
    if name in ("w", "V", "a_vi"):
        return name, None
    m = _POINT.match(name)
    if m:
        return "w@", float(m.group(1))
    hint = " (a point of the beam is written w@<x in m>, e.g. w@0.08)" if "@" in name else ""
    raise ValueError(f"{where}: unknown channel {name!r}{hint}; expected {_EXPECTED}")


def channel_unit(name: str) -> str:
    """The SI unit of channel `name`."""
    return CHANNEL_UNITS[parse_channel(name)[0]]


def is_channel(name: str) -> bool:
    """Whether `name` is a channel name (a CSV column that is measured, not extra)."""
    try:
        parse_channel(name)
    except ValueError:
        return False
    return True


def check_record_load(model: Harvester, R, where: str = "record"):
    """Refuse a load `R` (ohm; inf: open circuit; None: none given) for a model without an
    electrical block, and a load that is not > 0."""
    if R is None:
        return
    if model.electrical is None:
        raise ValueError(
            f"{where}: a load R = {R:g} ohm is given but the model has no electrical block "
            f"(use default_piezo_model, or add 'electrical' to params.json)"
        )
    if not (float(R) > 0):
        raise ValueError(f"{where}: the load R must be > 0 ohm (null: open circuit), got {R}")


def check_channels(model: Harvester, channels, where: str = "record"):
    """Refuse channels that `model` cannot produce: an unknown name, `V` without an
    electrical block, `w@x` with x outside $[0, L]$.

    **Raises:** `ValueError` naming `where`, the channel and the expected range."""
    L = float(model.beam.L)
    for c in channels:
        kind, x = parse_channel(c, where)
        if kind == "V" and model.electrical is None:
            raise ValueError(
                f"{where}: channel V (voltage) needs the model's electrical block (use "
                f"default_piezo_model, or add 'electrical' to params.json)"
            )
        if kind == "w@" and not (0.0 <= x <= L * (1 + 1e-12)):
            raise ValueError(
                f"{where}: channel {c!r}: x = {x:g} m is outside the beam, 0 <= x <= L = {L:g} m"
            )


def _mode_values(model: Harvester, x):
    """$z_i(x)$ of the model's modes at the point `x` (m), traceable in L."""
    L = model.beam.L
    return jnp.stack(
        [mode_shape(x / L, float(lam), 0, xp=jnp) for lam in cantilever_roots(model.n_modes)]
    )


def channel_signal(model: Harvester, table, traj, channel: str):
    """The samples (T,) of `channel` in one (unbatched) [`Trajectory`][] of `model`
    (traceable; `table` the [`ForceTable`][] it ran with, needed by `a_vi` only)."""
    kind, x = parse_channel(channel)
    n = model.n_modes
    if kind == "w":
        return traj.out["w"]
    if kind == "V":
        return traj.out["V"]
    if kind == "w@":
        return traj.y[:, :n] @ _mode_values(model, x)
    modal = model.modal()
    args = (model, modal, table, table.interpolator(), traj.U)
    ydot = jax.vmap(lambda t, y: vector_field(t, y, args))(traj.t, traj.y)
    return ydot[:, n : 2 * n] @ modal.z_tip


def observe_channel(model: Harvester, traj, channel: str, table=None):
    """A measured channel as the model predicts it (module docstring): `w` (m), `V` (V),
    `w@x` (m, x in m) or `a_vi` (m/s^2), sampled at `traj.t` (s).

    **Arguments:** `model` the [`Harvester`][] that `traj` (a [`Trajectory`][] of
    [`simulate`][]) was run with; `channel` a channel name; `table` the [`ForceTable`][] of
    the run (default: the embedded one; only `a_vi` uses it).

    **Returns:** an array shaped like `traj.t`.

    **Raises:** `ValueError` for an unknown channel, `V` without an electrical block, or
    `w@x` outside the beam."""
    from ._defaults import table_or_default

    check_channels(model, [channel], "observe_channel")
    table = table_or_default("observe_channel", model, table)
    return channel_signal(model, table, traj, channel)


def validate_channel(t, name: str, values, where: str) -> np.ndarray:
    """A channel column as a float array: its name known, as long as `t`, finite and
    varying. **Raises:** `ValueError` naming `where`, the column and the row."""
    parse_channel(name, where)
    v = np.asarray(values, dtype=float)
    if v.shape != np.shape(t):
        raise ValueError(f"{where}: column {name}: {v.shape} values for {np.shape(t)} times")
    bad = np.nonzero(~np.isfinite(v))[0]
    if len(bad):
        raise ValueError(f"{where}, row {bad[0] + 2}: non-finite {name} = {v[bad[0]]}")
    if np.ptp(v) <= 0:
        raise ValueError(
            f"{where}: column {name} does not vary (every sample is {v[0]:g} "
            f"{channel_unit(name)}): the sensor recorded nothing"
        )
    return v


SCALE_RATIO = 100.0
"""A measured channel more than this many times larger than the start model's is flagged."""


def scale_warning(name: str, channel: str, a_data: float, a_model: float) -> str | None:
    """A warning (also returned as text) when a record's channel amplitude is more than
    `SCALE_RATIO` times the start model's: a voltage in mV read as V, say."""
    if not (np.isfinite(a_model) and a_model > 0 and a_data > SCALE_RATIO * a_model):
        return None
    unit = channel_unit(channel)
    msg = (
        f"record {name!r}, column {channel}: amplitude {a_data:.4g} {unit}, "
        f"{a_data / a_model:.0f}x the {a_model:.4g} {unit} the start model gives: is the "
        f"column in {unit}? (a voltage in mV read as V is 1000x too large)"
    )
    warnings.warn(msg, ChannelWarning, stacklevel=3)
    return msg

"""Host work beside a sweep's lanes: the CLI's overlap of its own start-up with the compute.

The CLI registers work that needs no result of the sweep (`beside_lanes`: the import of
matplotlib for the sweep figure, 0.3 s); [`feh_jax.sweep`][] starts it in a background
thread once it has dispatched its lanes (`start_beside_lanes`), so that it overlaps
their computation instead of following it (XLA computes the lanes with Python's lock
released).
"""

from __future__ import annotations

import threading

__all__ = ["beside_lanes", "start_beside_lanes"]

# Host work to run in a background thread while the next sweep's lanes compute.
_BESIDE: list = []


def beside_lanes(fn) -> None:
    """Run `fn()` in a background thread once the next [`feh_jax.sweep`][] has dispatched
    its lanes. An exception in `fn` stays in its thread."""
    _BESIDE.append(fn)


def start_beside_lanes() -> None:
    """Start every registered function in its own daemon thread, once."""
    while _BESIDE:
        threading.Thread(target=_BESIDE.pop(0), daemon=True).start()

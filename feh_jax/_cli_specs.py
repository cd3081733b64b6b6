"""The CLI's range specifications: `START:STOP:COUNT` or a comma list of speeds, and
`START:STOP` spans (SI units), parsed into numbers or a `click.BadParameter` that says what
was expected."""

from __future__ import annotations

import click
import numpy as np

__all__ = ["speeds", "span", "continuation_range"]


def speeds(spec: str) -> np.ndarray:
    """The speeds (m/s) of `START:STOP:COUNT` (evenly spaced) or `a,b,c`."""
    try:
        if ":" in spec:
            a, b, n = spec.split(":")
            n = int(n)
            if n < 1:
                raise ValueError
            return np.linspace(float(a), float(b), n)
        return np.array([float(v) for v in spec.split(",")])
    except ValueError:
        raise click.BadParameter(
            f"expected start:stop:count or a comma list, got {spec!r}"
        ) from None


def span(spec, what):
    """START:STOP as two different floats."""
    try:
        a, b = (float(v) for v in spec.split(":"))
    except (ValueError, AttributeError):
        raise click.BadParameter(f"{what}: expected START:STOP, got {spec!r}") from None
    if a == b:
        raise click.BadParameter(f"{what}: START and STOP must differ")
    return a, b


def continuation_range(U, param, prange):
    """`(range, fixed U)`: the span of U itself, or of `param` at one fixed speed."""
    if param == "U":
        return span(U, "--U"), None
    if prange is None:
        raise click.BadParameter("--param needs --range START:STOP")
    try:
        return span(prange, "--range"), float(U)
    except ValueError:
        raise click.BadParameter("with --param, --U is one speed (m/s)") from None

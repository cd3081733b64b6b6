"""Each discovered term as an effect: the source of an [`AbstractEffect`][] subclass per
term (written to `DIR/discovered_effects.py`, and executed here so that the same class
serves the refit and `params.json`), and its NumPy expression with the values written in.

A term's force acts at the tip: its generalised force is $F\\,\\mathbf z(L)$ (N), as
`lift_offset`'s. The expression language is NumPy's: `w` (m), `dw` (m/s), `U` (m/s), `t`
(s), `+ - * / **`, `sin`, `cos`, `tanh`, `exp`, `abs`, `sign`, `sqrt`, `pi`.
"""

from __future__ import annotations

import re
import sys
import types

from .sparse import Term

__all__ = ["HEADER", "class_source", "effect_classes", "expression"]

HEADER = '''"""Effects discovered by feh_jax.diagnose(..., discover=True): one AbstractEffect per term.

Import this module before loading a params.json that names them.
"""

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jax.numpy import abs, cos, exp, pi, sign, sin, sqrt, tanh  # noqa: F401, A004

from feh_jax import AbstractEffect, Coefficient
'''

_META = {
    "c": "Coefficient(scale={v!r})",
    "A": "Coefficient(scale={v!r}, unit='N')",
    "f": "Coefficient(transform='log', sign=1, positive=True, unit='Hz', lines='Hz')",
    "F_c": "Coefficient(scale={v!r}, unit='N')",
    "v_s": "Coefficient(transform='log', sign=1, positive=True, unit='m/s')",
}


def _names(term: Term, prefix: str) -> str:
    """The term's expression with each coefficient `k` read as `prefix + k`."""
    out = term.expression
    for k in sorted(term.coefficients, key=len, reverse=True):
        out = re.sub(rf"\b{k}\b", prefix + k, out)
    return out


def expression(term: Term, values: dict) -> str:
    """The term's NumPy expression with the coefficients' `values` written in."""
    out = term.expression
    for k in sorted(term.coefficients, key=len, reverse=True):
        out = re.sub(rf"\b{k}\b", f"({values[k]!r})", out)
    return out


def class_source(term: Term, index: int, values: dict | None = None) -> str:
    """The source of the effect class of `term` (`discovered_<index>`), with `values` (or
    the term's starts) as the field defaults."""
    values = values or term.coefficients
    name = f"discovered_{index}"
    keys = tuple(term.coefficients)
    typical = term.scales or values
    meta = ", ".join(f"{k!r}: " + _META[k].format(v=abs(typical[k]) or 1.0) for k in keys)
    fields = "\n".join(
        f"    {k}: float = eqx.field(converter=jnp.asarray, default={values[k]!r})" for k in keys
    )
    return f'''

class Discovered{index}(AbstractEffect):
    """Discovered tip force (N): {term.expression}."""

    name: ClassVar[str] = {name!r}
    coefficients: ClassVar[tuple] = {keys!r}
    meta: ClassVar[dict] = {{{meta}}}
    signature: ClassVar[str] = {("discovered: " + term.expression)!r}
{fields}

    def force(self, ctx):
        w, dw, U, t = ctx.w_tip, ctx.dw_tip, ctx.U, ctx.t  # noqa: F841
        return ({_names(term, "self.")}) * ctx.modal.z_tip
'''


def effect_classes(source: str) -> dict:
    """Execute `source` (HEADER and the classes); **returns** {effect name: class}."""
    module = types.ModuleType("feh_jax_discovered_effects")
    sys.modules[module.__name__] = module  # dataclasses read a class's module
    exec(compile(source, "discovered_effects.py", "exec"), module.__dict__)  # noqa: S102
    return {
        v.name: v
        for v in module.__dict__.values()
        if isinstance(v, type) and v.__name__.startswith("Discovered") and hasattr(v, "name")
    }

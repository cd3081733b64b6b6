"""One parameter followed: the `model` argument of `feh_jax.diagnose`, from the call to the
vector field (`feh_jax._model.vector_field`).

The walk is read off the running code, not guessed from names: `diagnose` runs on a small
generated campaign under `sys.setprofile`, and at the first call of the vector field the
Python stack is taken and the run stopped (before any compilation of the fit). The walk is
the chain of feh_jax frames from `diagnose` down to the vector field:

- **stops**: the functions on that chain, `diagnose` included, the vector field not (the
  count in which `least_squares -> minimise -> iterative_solve` is 3); frames of other
  libraries (jax, equinox, diffrax) are passed over. Each stop is checked to hold the model
  (a `Harvester` among its arguments, locals or closure, directly or in a field, item,
  partial or closure up to four levels deep); a stop that does not is marked.
- **climbs**: steps of the chain from a function in one module to a function in a module
  of a higher level. Levels come from the import map of `feh_jax/` (a module's level is one
  above the highest of the feh_jax modules it imports at module level; the modules of an
  import circle share one level): a climb is a lower module calling back into one that
  imports it, e.g. a solver calling a residual function handed down to it.
- **files**: the distinct modules on the chain.

Besides the chain, `touched` counts the distinct feh_jax functions outside the model's own
class (`_model`) that received the model among their arguments on the way, any path.

    PYTHONPATH=$PWD python benchmarks/walk.py [--json benchmarks/walk.json]
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import json
import pathlib
import sys

import feh_jax as fj
from feh_jax._model import Harvester


class _Reached(Exception):
    """Raised from the profiler at the first call of the vector field."""


def _holds_model(x, depth=3, seen=None) -> bool:
    """Whether `x` is a Harvester or holds one within `depth` levels."""
    if isinstance(x, Harvester):
        return True
    if depth == 0 or x is None or isinstance(x, str | int | float | bool | bytes):
        return False
    seen = set() if seen is None else seen
    if id(x) in seen:
        return False
    seen.add(id(x))
    if isinstance(x, dict):
        items = list(x.values())
    elif isinstance(x, list | tuple | set | frozenset):
        items = list(x)
    elif hasattr(x, "__dict__") and not isinstance(x, type) and not callable(x):
        items = list(vars(x).values())
    elif dataclasses.is_dataclass(x) and not isinstance(x, type):
        items = [getattr(x, f.name, None) for f in dataclasses.fields(x)]
    elif isinstance(x, functools.partial):
        items = [x.func, *x.args, *x.keywords.values()]
    elif callable(x) and getattr(x, "__closure__", None):
        items = [c.cell_contents for c in x.__closure__ if _cell_full(c)]
    else:
        return False
    return any(_holds_model(v, depth - 1, seen) for v in items[:200])


def _cell_full(c) -> bool:
    try:
        c.cell_contents  # noqa: B018
    except ValueError:
        return False
    return True


def _module_levels(root: pathlib.Path) -> dict:
    """Level of each feh_jax module from its module-level imports (circles share a level)."""
    mods = {}
    for p in sorted(root.rglob("*.py")):
        rel = p.relative_to(root.parent).with_suffix("")
        mods[".".join(rel.parts).removesuffix(".__init__")] = p
    edges = {m: set() for m in mods}
    for m, p in mods.items():
        pkg = m if p.name == "__init__.py" else m.rsplit(".", 1)[0]
        for node in ast.parse(p.read_text()).body:
            if isinstance(node, ast.ImportFrom):
                base = pkg
                for _ in range(max(node.level - 1, 0)):
                    base = base.rsplit(".", 1)[0]
                target = node.module if node.level == 0 else base
                if node.level and node.module:
                    target = f"{base}.{node.module}"
                # `from . import _x` depends on the module `_x`, not on the package.
                subs = [f"{target}.{a.name}" for a in node.names]
                cands = [s for s in subs if s in mods] or [target]
            elif isinstance(node, ast.Import):
                cands = [a.name for a in node.names]
            else:
                continue
            edges[m] |= {c for c in cands if c in mods and c != m}
    return _levels(edges)


def _levels(edges: dict) -> dict:
    """Longest-path level over the graph's strongly connected components (Tarjan)."""
    index, low, comp, stack, on, n = {}, {}, {}, [], set(), [0]

    def visit(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            while True:
                w = stack.pop()
                on.discard(w)
                comp[w] = v
                if w == v:
                    break

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in edges:
        if v not in index:
            visit(v)
    level = {}

    def depth(c):
        if c not in level:
            level[c] = 0
            deps = {comp[w] for v in edges if comp[v] == c for w in edges[v]} - {c}
            level[c] = max([depth(d) + 1 for d in deps] or [0])
        return level[c]

    return {v: depth(comp[v]) for v in edges}


def _chain(frame) -> list:
    """The feh_jax frames from `diagnose` down to `frame`'s caller: (module, name, holds)."""
    chain = []
    f = frame.f_back
    while f is not None:
        mod = f.f_globals.get("__name__", "")
        if mod.startswith("feh_jax"):
            chain.append((mod, f.f_code.co_qualname, _holds_model(dict(f.f_locals), 5)))
            if f.f_code is fj.diagnose.__code__:
                break
        f = f.f_back
    return chain[::-1]


def _through_solver(frame) -> bool:
    """Whether the vector field is called by diffrax's solve (not, e.g., a Jacobian at rest)."""
    f = frame.f_back
    while f is not None:
        if f.f_globals.get("__name__", "").startswith("diffrax"):
            return True
        f = f.f_back
    return False


def walk():
    """`(main, side, touched)`: the chain at the first call of the vector field by the ODE
    solve, the distinct chains of earlier calls (e.g. a Jacobian at rest), and the feh_jax
    functions that received the model on the way."""
    table = fj.default_table()
    model = fj.default_model()
    camp = fj.synthetic_campaign(model, table, (0.6,), T=12.0, fs=60.0, noise=2e-4, seed=0)
    settings = fj.DiagnoseSettings(transient=2.0, window=5.0, max_effects=1)
    target = fj._model.vector_field.__code__
    touched, side, main = {}, {}, []

    def prof(frame, event, arg):
        if event != "call":
            return
        if frame.f_code is target:
            chain = _chain(frame)
            if _through_solver(frame):
                main.extend(chain)
                raise _Reached
            side.setdefault(tuple((m, f) for m, f, _ in chain), chain)
            return
        mod = frame.f_globals.get("__name__", "")
        if mod.startswith("feh_jax") and mod != "feh_jax._model":
            co = frame.f_code
            n = co.co_argcount + co.co_kwonlyargcount
            args = [frame.f_locals.get(v) for v in co.co_varnames[:n]]
            if any(_holds_model(a, 2) for a in args):
                touched.setdefault(f"{mod}.{co.co_qualname}", True)

    sys.setprofile(prof)
    try:
        fj.diagnose(model, camp, table, settings=settings, progress=False)
    except _Reached:
        pass
    finally:
        sys.setprofile(None)
    if not main:
        raise RuntimeError("the ODE solve never called the vector field")
    return main, list(side.values()), sorted(touched)


def _count(chain, levels, show=True) -> dict:
    """Stops, climbs and files of a chain; printed step by step when `show`."""
    climbs = 0
    for i, (mod, fn, holds) in enumerate(chain):
        up = i > 0 and levels.get(mod, 0) > levels.get(chain[i - 1][0], 0)
        climbs += up
        mark = ("  ^ climb" if up else "") + ("" if holds else "  (model not found)")
        if show:
            print(f"{i + 1:3d}  L{levels.get(mod, 0):<2d} {mod}.{fn}{mark}")
    if show:
        print(f"     L{levels.get('feh_jax._model', 0):<2d} -> feh_jax._model.vector_field")
    return {"stops": len(chain), "climbs": climbs, "files": len({m for m, _, _ in chain})}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", default=None, help="write the walk as JSON here")
    a = ap.parse_args()
    chain, side, touched = walk()
    levels = _module_levels(pathlib.Path(fj.__file__).parent)
    print("The model's walk to the vector field of the ODE solve:")
    out = _count(chain, levels)
    for s in side:
        print("Before it, a side walk to the vector field:")
        _count(s, levels)
    out["touched"] = len(touched)
    print(json.dumps(out))
    if a.json:
        rows = [{"module": m, "function": f, "level": levels.get(m)} for m, f, _ in chain]
        doc = dict(out, chain=rows, side=[[f"{m}.{f}" for m, f, _ in s] for s in side])
        doc["touched_functions"] = touched
        pathlib.Path(a.json).write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()

"""The shape of the package itself: imports only go down, rooms stay small, other libraries
are used through their public APIs only, and every imported package is declared.

These are read from the source files (no import of feh_jax needed), so they run in
milliseconds and fail with the offending module or function named.
"""

import ast
import re
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "feh_jax"
MAX_MODULE_LINES = 600
MAX_BODY_LINES = 80
# Imported names that are not third-party distributions of their own.
_STDLIB = set(sys.stdlib_module_names)
# Import name -> distribution name, where they differ.
_DISTRIBUTION = {"yaml": "pyyaml"}


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _resolve(module: str, is_package: bool, node: ast.ImportFrom, mods) -> list[str]:
    """The modules an `ImportFrom` node imports: `from a import b` imports the module a.b
    where there is one, else the module a (b is then a name inside a)."""
    if node.level == 0:
        base = node.module or ""
    else:
        pkg = module.split(".") if is_package else module.split(".")[:-1]
        pkg = pkg[: len(pkg) - (node.level - 1)]
        base = ".".join(pkg + ([node.module] if node.module else []))
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]


def import_graph() -> dict[str, set[str]]:
    """Edges module -> modules of the package it imports, at top level or inside functions
    alike (an import inside a function is still a dependency)."""
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        is_package = path.name == "__init__.py"
        for node in ast.walk(tree):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = _resolve(mod, is_package, node, mods)
            for name in names:
                if name in mods and name != mod:
                    graph[mod].add(name)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of `graph` as a list of nodes (first == last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                return stack[stack.index(m) :] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def test_find_cycle_finds_a_planted_circle():
    # The checker itself must be able to fail.
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_imports_only_go_down():
    """No import circle in feh_jax, counting imports inside functions: a circle dodged by a
    local import is still a circle."""
    graph = import_graph()
    assert find_cycle(graph) is None, f"import circle: {' -> '.join(find_cycle(graph))}"


def _body_length(fn) -> int:
    body = fn.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]  # the docstring does not count
    return body[-1].end_lineno - body[0].lineno + 1 if body else 0


def test_rooms_are_small():
    """Modules of at most 600 lines, function bodies of at most 80 (docstring excluded)."""
    big, long_ = [], []
    for mod, path in _modules().items():
        src = path.read_text(encoding="utf-8")
        if src.count("\n") > MAX_MODULE_LINES:
            big.append(f"{mod} ({src.count(chr(10))} lines)")
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = _body_length(node)
                if n > MAX_BODY_LINES:
                    long_.append(f"{mod}.{node.name} ({n} lines)")
    assert not big, f"modules over {MAX_MODULE_LINES} lines: {big}"
    assert not long_, f"function bodies over {MAX_BODY_LINES} lines: {long_}"


_PRIVATE = re.compile(r"\bjax\._src\b|\bequinox\._|\beqx\._[a-z]")


def test_public_apis_only():
    """No private module of another library is imported or touched (they change without
    notice between releases)."""
    hits = []
    for mod, path in _modules().items():
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if _PRIVATE.search(line):
                hits.append(f"{mod}:{i}: {line.strip()}")
    assert not hits, "private internals of other libraries:\n" + "\n".join(hits)


def _third_party_imports() -> set[str]:
    names = set()
    for path in _modules().values():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return {n for n in names if n not in _STDLIB and n != "feh_jax"}


def _declared() -> set[str]:
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    reqs = meta["dependencies"]
    return {re.split(r"[<>=!~\[ ;]", r, maxsplit=1)[0].lower().replace("-", "_") for r in reqs}


def test_every_import_is_declared():
    """Every third-party package that feh_jax imports is a declared dependency (one that is
    only installed because another package needs it can disappear with that package)."""
    declared = _declared()
    missing = sorted(
        n for n in _third_party_imports() if _DISTRIBUTION.get(n, n).lower() not in declared
    )
    assert not missing, f"imported but not declared in pyproject.toml: {missing}"


@pytest.mark.parametrize("checker", [test_rooms_are_small])
def test_room_checker_can_fail(tmp_path, monkeypatch, checker):
    # A planted oversize module and function must be reported.
    pkg = tmp_path / "feh_jax"
    pkg.mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_BODY_LINES + 1))
    (pkg / "big.py").write_text(f'def f():\n    """Doc."""\n{body}\n' + "\n" * 600)
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", pkg)
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    with pytest.raises(AssertionError, match="big"):
        checker()

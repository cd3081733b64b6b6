"""MkDocs hooks: keep the API reference complete as modules move.

- Every public name of `feh_jax/__init__.py` must have its `::: feh_jax.NAME` block on an
  API page; a missing one is a warning, so `mkdocs build --strict` fails on it.
- Before each `::: feh_jax.NAME` an anchor `NAME` is added, so that a docstring's short link
  [`NAME`][] resolves even where the module that holds the docstring does not import NAME
  (elsewhere mkdocstrings' `scoped_crossrefs` resolves it through the module's imports).
- `api/internals.md` is written from the modules that exist now: each private module's
  names that `feh_jax` does not re-export, so that links to them resolve too (by their full
  path, by scope, or by a bare anchor where the name is unique). Names with a leading
  underscore are listed only where a docstring links to them or their own docstring holds a
  link, so that the build checks every link of every docstring.

The package is read with `ast`, not imported: the build needs neither jax nor a device.
"""

import ast
import logging
import re
from pathlib import Path

log = logging.getLogger("mkdocs.hooks.feh_jax")

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "feh_jax"
_BLOCK = re.compile(r"^::: feh_jax\.(\w+)\s*$", re.M)
_LINK = re.compile(r"\[`?([A-Za-z_][\w.]*)`?\]\[\]")


def _public_names():
    tree = ast.parse((PKG / "__init__.py").read_text())
    names = set()
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            names.update(a.asname for a in node.names if a.asname == a.name)
        elif isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets
        ):
            names.update(ast.literal_eval(node.value))
    return names | {"plots"}


def _modules():
    """Private modules (`feh_jax/_x.py`, `feh_jax/_x/...`) as dotted paths, in name order."""
    out = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if len(parts) > 1 and any(p.startswith("_") and p != "__init__" for p in parts[1:]):
            out.append((".".join(parts), path))
    return out


def _linked_private_names():
    names = set()
    for path in PKG.rglob("*.py"):
        for m in _LINK.finditer(path.read_text()):
            last = m.group(1).rsplit(".", 1)[-1]
            if last.startswith("_") and not last.startswith("__"):
                names.add(last)
    return names


def _defined(path):
    """Names a module defines at top level (not the ones it imports), and the set of those
    whose docstring holds a link (rendered so that the build checks the link)."""
    names, linking = [], set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.append(node.name)
            if _LINK.search(ast.get_docstring(node) or ""):
                linking.add(node.name)
        elif isinstance(node, ast.Assign):
            names += [t.id for t in node.targets if isinstance(t, ast.Name)]
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.append(node.target.id)
    return list(dict.fromkeys(names)), linking


def _internals():
    """Each private module's docstring, then each of its own names as a block of its own,
    with a bare anchor where the name is unique (a short link then resolves wherever the
    name lives, even from a module that does not import it)."""
    public, linked = _public_names(), _linked_private_names()
    per_module = {}
    for dotted, path in _modules():
        names, linking = _defined(path)
        per_module[dotted] = [
            n
            for n in names
            if n not in public
            and not n.startswith("__")
            and (not n.startswith("_") or n in linked or n in linking)
        ]
    count = {}
    for names in per_module.values():
        for n in names:
            count[n] = count.get(n, 0) + 1
    blocks = []
    for dotted, names in per_module.items():
        blocks.append(f"::: {dotted}\n    options:\n      members: false\n")
        for n in names:
            anchor = f"[](){{#{n}}}\n\n" if count[n] == 1 else ""
            blocks.append(f"{anchor}::: {dotted}.{n}\n    options:\n      heading_level: 3\n")
    return "\n".join(blocks)


def on_page_markdown(markdown, page, config, files):
    if page.file.src_uri == "api/internals.md":
        markdown = markdown.replace("<!-- internals -->", _internals())
    if page.file.src_uri.startswith("api/"):
        markdown = _BLOCK.sub(lambda m: f"[](){{#{m.group(1)}}}\n\n{m.group(0)}", markdown)
    return markdown


def on_files(files, config):
    documented = set()
    for f in files:
        if f.src_uri.startswith("api/") and f.src_uri.endswith(".md"):
            documented.update(_BLOCK.findall(Path(f.abs_src_path).read_text()))
    for name in sorted(_public_names() - documented):
        log.warning("feh_jax.%s is public but on no API page (docs/api/*.md)", name)
    for name in sorted(documented - _public_names()):
        log.warning("docs/api documents feh_jax.%s, which feh_jax does not export", name)
    return files

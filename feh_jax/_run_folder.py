"""One run per output folder, checked before the work, described by a manifest written last.

A `feh-jax` command that writes into `--out` opens a [`RunFolder`][] before it computes
anything:

1. the folder is created and a probe file written and removed, so that an unwritable, full
   or misplaced `--out` fails in a moment with one line, not after the work;
2. a folder that holds another run (a `run.json`, or a file this command writes) is refused
   unless `overwrite` is given.

When the results are ready, `begin()` writes `run.json` with `"finished": false` and removes
the earlier run's files (those its manifest lists or its command writes; never this run's
inputs), and `finish()` rewrites it with the files written, their sizes and SHA-256, and
`"finished": true`. Each file itself is written atomically ([`atomic_path`][]), so a kill
leaves every file whole and `run.json` saying whether the set is.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import fnmatch
import hashlib
import json
import os
import sys
import uuid

from ._jsonio import write_json

__all__ = ["MANIFEST", "WRITES", "OutputError", "RunFolder", "input_files"]

MANIFEST = "run.json"

# The files each command writes into its --out (shell patterns): a folder holding one of
# them holds another run. The tests check every file a command writes against its patterns.
WRITES = {
    "reproduce": ("reproduce.json", "fig4_record.png", "fig5_comparison.png", "fig7_power.png"),
    "defaults": ("params.json", "force_table.csv"),
    "calibrate": (
        "calibration.json",
        "params.json",
        "force_table.csv",
        "fig5_record*.png",
        "loss_history.png",
    ),
    "sweep": ("sweep.json", "sweep.npz", "sweep.png"),
    "diagnose": ("diagnosis.json", "params.json", "disagreement.png", "spectra.png", "gap.png"),
    "continue": ("branch.json", "bifurcation.png"),
    "optimize": ("optimize.json", "params.json", "optimize.png"),
    "infer-defaults": (
        "params.json",
        "force_table.csv",
        "reconstructed_fig4.csv",
        "provenance.json",
        "electrical.json",
    ),
}


class OutputError(ValueError):
    """An output place that cannot take this run's files (unwritable, or another run's)."""


def _sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _describe(path) -> dict:
    return {"path": os.path.abspath(path), "bytes": os.path.getsize(path), "sha256": _sha256(path)}


def input_files(params=None, table=None, campaign=None) -> dict:
    """The input files of a run as `{role: path}`: params, table, the campaign manifest and
    each record it names (`record:<file>`); a record that the manifest names badly is left
    to the campaign loader, whose message is the one to see."""
    files = {k: v for k, v in (("params", params), ("table", table)) if v is not None}
    if campaign is not None:
        files["campaign"] = campaign
        with contextlib.suppress(OSError, ValueError, TypeError, AttributeError, RecursionError):
            with open(campaign, encoding="utf-8") as fh:
                records = json.load(fh).get("records", [])
            base = os.path.dirname(os.path.abspath(campaign))
            for r in records:
                f = r.get("file") if isinstance(r, dict) else None
                if isinstance(f, str) and os.path.isfile(os.path.join(base, f)):
                    files[f"record:{f}"] = os.path.join(base, f)
    return files


def _files(folder) -> dict:
    """`{name: (inode, mtime_ns, size)}` of the plain, non-hidden files of `folder`."""
    out = {}
    with os.scandir(folder) as it:
        for e in it:
            if not e.name.startswith(".") and e.is_file(follow_symlinks=False):
                st = e.stat(follow_symlinks=False)
                out[e.name] = (st.st_ino, st.st_mtime_ns, st.st_size)
    return out


def _plain(name) -> bool:
    """A bare file name inside the folder (a manifest's entry is never followed elsewhere)."""
    return isinstance(name, str) and name == os.path.basename(name) and name not in ("", ".", "..")


def _list(d, key) -> list:
    v = d.get(key)
    return v if isinstance(v, list) else []


def _option(v):
    return v if isinstance(v, str | int | float | bool | tuple | list | type(None)) else str(v)


def _probe(folder, what):
    """Write and remove a small file in `folder`: an unwritable or full folder fails now."""
    probe = os.path.join(folder, f".feh_jax-probe-{uuid.uuid4().hex}")
    try:
        with open(probe, "x") as fh:
            fh.write("probe\n")
    except OSError as e:
        with contextlib.suppress(OSError):
            os.unlink(probe)
        raise OutputError(f"{what}: cannot write in {folder} ({e.strerror})") from None
    os.unlink(probe)


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _version() -> str:
    from . import __version__  # the code that runs (an installed copy may differ)

    return __version__


@dataclasses.dataclass
class RunFolder:
    """The output place of one run: a folder (`file` False) or one file in a folder.

    Open it with `RunFolder.open` before the work, call `begin()` before the first write
    and `finish()` after the last."""

    folder: str
    manifest: str
    writes: tuple
    record: dict
    file: str | None = None
    replacing: tuple = ()
    _before: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def open(cls, out, command, *, inputs=None, options=None, overwrite=False, file=False):
        """Check `out` for `command` (a key of `WRITES`, or any name with `file`) before any
        work. `inputs` `{role: path}` are hashed into the manifest and never removed;
        `options` the parsed command line. With `file`, `out` is one file, replaced
        atomically: its folder must exist, and its manifest is `<out>.run.json`.

        **Raises:** [`OutputError`][] naming the place and the remedy."""
        out = os.fspath(out)
        inputs = {k: v for k, v in (inputs or {}).items() if v is not None}
        if file:
            folder = os.path.dirname(os.path.abspath(out))
            if not os.path.isdir(folder):
                why = "is not a folder" if os.path.exists(folder) else "does not exist"
                raise OutputError(f"--out {out}: {folder} {why}")
            writes, manifest = (os.path.basename(out),), f"{out}.run.json"
        else:
            try:
                os.makedirs(out, exist_ok=True)
            except OSError as e:
                raise OutputError(f"--out {out}: cannot create the folder ({e.strerror})") from None
            folder, writes, manifest = out, WRITES.get(command, ()), os.path.join(out, MANIFEST)
        _probe(folder, f"--out {out}")
        record = {
            "command": command,
            "feh_jax_version": _version(),
            "argv": list(sys.argv),
            "options": {k: _option(v) for k, v in (options or {}).items()},
            "inputs": {k: _describe(p) for k, p in inputs.items()},
            "writes": list(writes),
            "started": _now(),
        }
        run = cls(folder, manifest, tuple(writes), record, out if file else None)
        if not file:
            run.replacing = run._previous(out, overwrite, inputs.values())
        return run

    def _previous(self, out, overwrite, inputs) -> tuple:
        """The files of an earlier run here (refused without `overwrite`), less `inputs`."""
        present = set(_files(self.folder))
        old, partial = {}, False
        if os.path.exists(self.manifest):
            try:
                with open(self.manifest, encoding="utf-8") as fh:
                    old = json.load(fh)
                old = old if isinstance(old, dict) else {}
            except (OSError, ValueError):
                old = {}
            partial = old.get("finished") is not True
        # Only the patterns feh-jax itself writes, and only bare names: a manifest edited by
        # hand can never make --overwrite remove anything else.
        known = {p for ps in WRITES.values() for p in ps}
        patterns = list(self.writes) + [p for p in _list(old, "writes") if p in known]
        listed = [e.get("name") if isinstance(e, dict) else e for e in _list(old, "files")]
        listed += _list(old, "replacing")
        names = {n for n in present if any(fnmatch.fnmatchcase(n, p) for p in patterns)}
        names |= {n for n in listed if _plain(n) and n in present}
        names.discard(MANIFEST)
        keep = {os.path.realpath(p) for p in inputs}
        names = {n for n in names if os.path.realpath(os.path.join(self.folder, n)) not in keep}
        if (names or os.path.exists(self.manifest)) and not overwrite:
            what = "a partial run (run.json: finished false)" if partial else "another run's files"
            shown = sorted(names | ({MANIFEST} if os.path.exists(self.manifest) else set()))
            more = f" and {len(shown) - 4} more" if len(shown) > 4 else ""
            raise OutputError(
                f"--out {out} holds {what} ({', '.join(shown[:4])}{more}); pass --overwrite to "
                "replace them, or choose another folder"
            )
        return tuple(sorted(names))

    def begin(self) -> None:
        """Before the first write: `run.json` with `"finished": false` (listing the earlier
        files being replaced, so that a kill now leaves them findable), then those removed."""
        write_json(self.manifest, self.record | {"finished": False, "replacing": self.replacing})
        for name in self.replacing:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(os.path.join(self.folder, name))
        self._before = _files(self.folder)

    def finish(self) -> list:
        """After the last write: `run.json` with the files written and `"finished": true`.

        **Returns:** the names of the files written."""
        now = _files(self.folder)
        skip = {os.path.basename(self.manifest)}
        names = sorted(n for n, s in now.items() if self._before.get(n) != s and n not in skip)
        if self.file is not None:
            names = [n for n in names if n in self.writes]
        files = [
            {"name": n, "bytes": now[n][2], "sha256": _sha256(os.path.join(self.folder, n))}
            for n in names
        ]
        write_json(self.manifest, self.record | {"files": files, "ended": _now(), "finished": True})
        return names

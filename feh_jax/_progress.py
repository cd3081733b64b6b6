"""Progress of long loops on stderr: a tqdm bar on a terminal, plain lines in a log.

On a terminal the bar redraws in place. When stderr is a file or a pipe (a log, CI), a
redrawn bar shows only as its first state, so instead a plain line is written every
`log_every` seconds, and `close` always writes a final summary line. `stage` writes one
line per stage of a command that has no loop to count.
"""

from __future__ import annotations

import os
import sys
import time

# tqdm.std, not tqdm.auto: the bar is drawn on a terminal only, and tqdm.auto warns in a
# notebook without ipywidgets (the warning, with a machine path, stood in every notebook).
from tqdm import tqdm


def _seconds_running() -> float:
    """How long this process has run (s), from Linux's /proc; 0 where that is not readable."""
    try:
        with open("/proc/self/stat") as f:
            start = float(f.read().rsplit(")", 1)[1].split()[19]) / os.sysconf("SC_CLK_TCK")
        with open("/proc/uptime") as f:
            return max(float(f.read().split()[0]) - start, 0.0)
    except (OSError, ValueError, IndexError):
        return 0.0


# The clock of `stage`: the process's start (Linux), else the import of this module, so that a
# command's lines count the interpreter's and the package's imports too.
_T0 = time.perf_counter() - _seconds_running()


def stage(command: str, what: str, stream=None) -> None:
    """One progress line on stderr, `feh-jax <command> [12.3 s]: <what>`, the seconds since
    the process started: a command that compiles or integrates for minutes says so within
    seconds, before its first program is built, and its later lines say where the time
    went."""
    stream = stream or sys.stderr
    stream.write(f"feh-jax {command} [{time.perf_counter() - _T0:.1f} s]: {what}\n")
    stream.flush()


def _fmt(info: dict) -> str:
    return " ".join(f"{a}={v:.4g}" if isinstance(v, float) else f"{a}={v}" for a, v in info.items())


class Progress:
    """`with Progress(total, "calibrating") as bar: bar.update(k, loss=...)`.

    `t0` is the `time.perf_counter()` from which the seconds count (default: now): a command
    passes the moment it was called, so that its lines count all of its time (compilation,
    the start's simulation) and not only that of its iterations. `first`, when given, is a
    line written at once (`desc 0/total 0.4s: first`), before any work that compiles."""

    def __init__(
        self,
        total: int,
        desc: str = "",
        enabled: bool = True,
        stream=None,
        width=24,
        log_every=10.0,
        t0=None,
        first=None,
    ):
        self.total, self.desc, self.enabled = total, desc, enabled
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter() if t0 is None else float(t0)
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._log_every = log_every
        self._last = -float("inf")
        self._k, self._info, self._closed = 0, {}, False
        self._bar = None
        if enabled and self._tty:
            self._bar = tqdm(
                total=total,
                desc=desc,
                file=self.stream,
                ncols=80 + width,
                leave=True,
                mininterval=0.2,
            )
            self._bar.start_t -= time.perf_counter() - self.t0  # its clock from t0 too
        if enabled and first:
            self.note(first)

    def __enter__(self):
        return self

    def note(self, what: str):
        """One line now, with the seconds since `t0`: what the command is doing."""
        if not self.enabled:
            return
        line = f"{self.desc} {self._k}/{self.total} {time.perf_counter() - self.t0:.1f}s: {what}"
        if self._bar is not None:
            self._bar.write(line, file=self.stream)
        else:
            self.stream.write(line + "\n")
            self.stream.flush()

    def update(self, k: int, **info):
        if not self.enabled:
            return
        self._k, self._info = k, info
        if self._bar is not None:
            self._bar.set_postfix_str(_fmt(info), refresh=False)
            self._bar.update(k - self._bar.n)
            return
        now = time.perf_counter()
        if now - self._last >= self._log_every:
            self._last = now
            self.stream.write(f"{self.desc} {k}/{self.total} {now - self.t0:.1f}s {_fmt(info)}\n")
            self.stream.flush()

    def close(self, message: str = ""):
        if not self.enabled or self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        # The last line a log shows: how far it got, how long it took, the last values.
        line = f"{self.desc}: {self._k}/{self.total} in {time.perf_counter() - self.t0:.1f}s"
        if self._info:
            line += f" ({_fmt(self._info)})"
        if message:
            line += f"; {message}"
        self.stream.write(line + "\n")
        self.stream.flush()

    def __exit__(self, *exc):
        self.close()
        return False

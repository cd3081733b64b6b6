"""A dependency-free progress bar for long loops (stderr; silent when disabled)."""

from __future__ import annotations

import sys
import time


class Progress:
    """`with Progress(total, "calibrating") as bar: bar.update(k, loss=...)`."""

    def __init__(self, total: int, desc: str = "", enabled: bool = True, stream=None, width=24):
        self.total, self.desc, self.enabled, self.width = total, desc, enabled, width
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = 0.0

    def __enter__(self):
        return self

    def update(self, k: int, **info):
        if not self.enabled:
            return
        now = time.perf_counter()
        final = k >= self.total
        if not final and now - self._last < (0.2 if self._tty else 5.0):
            return
        self._last = now
        frac = min(k / max(self.total, 1), 1.0)
        bar = "#" * int(frac * self.width) + "." * (self.width - int(frac * self.width))
        extra = " ".join(
            f"{a}={v:.4g}" if isinstance(v, float) else f"{a}={v}" for a, v in info.items()
        )
        line = f"{self.desc} [{bar}] {k}/{self.total} {now - self.t0:6.1f}s {extra}"
        self.stream.write(("\r" + line) if self._tty else (line + "\n"))
        self.stream.flush()

    def close(self, message: str = ""):
        if self.enabled:
            if self._tty:
                self.stream.write("\n")
            if message:
                self.stream.write(f"{self.desc}: {message}\n")
            self.stream.flush()

    def __exit__(self, *exc):
        self.close()
        return False

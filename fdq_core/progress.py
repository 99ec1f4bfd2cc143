"""Progress output that suits where it goes: a tqdm bar on a terminal, a plain line every few seconds
into a file or pipe.

Why: tqdm redraws with carriage returns; written to a log file (CI, `make main > log`, a child
process's pipe) one run of the main job was hundreds of KB of redraws. Every progress display of
fdq goes through `progress_bar`, so the rule holds everywhere.
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO

LINE_INTERVAL_S = 10.0  # seconds between progress lines when the output is not a terminal


def is_terminal(file: TextIO) -> bool:
    try:
        return bool(file.isatty())
    except (AttributeError, ValueError):  # closed or file-like without isatty
        return False


class LineProgress:
    """The subset of tqdm's interface fdq uses (update, set_postfix, close), printing one line at
    most every `interval_s` seconds, and a last line at close."""

    def __init__(self, total: int | None, desc: str, unit: str, file: TextIO, interval_s: float = LINE_INTERVAL_S,
                 initial: int = 0) -> None:
        self.total, self.desc, self.unit, self.file, self.interval_s = total, desc, unit, file, interval_s
        self.n = initial
        self._start_n = initial
        self.postfix = ""
        self._t0 = self._last = time.monotonic()
        self._closed = False

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.monotonic()
        if now - self._last >= self.interval_s:
            self._last = now
            self._write(now)

    def set_postfix(self, ordered_dict: dict[str, Any] | None = None, refresh: bool = True, **kwargs: Any) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def _write(self, now: float) -> None:
        elapsed = now - self._t0
        rate = (self.n - self._start_n) / elapsed if elapsed > 0 else 0.0
        done = f"{self.n}/{self.total}" if self.total else f"{self.n}"
        pct = f" ({100 * self.n / self.total:.0f}%)" if self.total else ""
        eta = ""
        if self.total and rate > 0 and self.n < self.total:
            eta = f", {(self.total - self.n) / rate:.0f} s left"
        extra = f" [{self.postfix}]" if self.postfix else ""
        print(f"{self.desc}: {done} {self.unit}{pct}, {rate:.3g} {self.unit}/s, {elapsed:.0f} s{eta}{extra}",
              file=self.file, flush=True)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._write(time.monotonic())


class _Disabled:
    n = 0

    def update(self, n: int = 1) -> None:
        self.n += n

    def set_postfix(self, *args: Any, **kwargs: Any) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: int | None, desc: str, unit: str = "it", enabled: bool = True, file: TextIO | None = None,
                 initial: int = 0, interval_s: float = LINE_INTERVAL_S) -> Any:
    """A tqdm bar on a terminal, a LineProgress otherwise, a no-op when disabled."""
    if not enabled:
        return _Disabled()
    file = file if file is not None else sys.stderr
    if is_terminal(file):
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit=unit, file=file, initial=initial, unit_scale=unit == "step")
    return LineProgress(total, desc, unit, file, interval_s=interval_s, initial=initial)

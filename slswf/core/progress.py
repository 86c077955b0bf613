"""Progress that fits where it is written: a tqdm bar on a terminal; on a file or a pipe (a Slurm
log, `2> log`) a plain line per tenth of the work (or per item, for a few items) with the
elapsed time and the time left, instead of hundreds of redrawn bars."""
from __future__ import annotations

import sys
import time
from typing import IO, Any

from tqdm import tqdm


class LineProgress:
    """The part of tqdm's interface slswf uses, written as whole lines."""

    def __init__(self, total: float, desc: str, unit: str, initial: float = 0.0, file: IO[str] | None = None, every: float = 0.1,
                 cap: bool = False):
        self.total, self.desc, self.unit, self.cap = float(total), desc, unit, cap
        self.n = self.n0 = float(initial)  # n0: done before this process (a resumed run): not in the rate
        self.file = file or sys.stderr
        self.start = time.monotonic()
        self.step = max(self.total * every, 1.0) if unit in ("case", "rung") else self.total * every  # items: one line each
        self.next = self.n + self.step if self.total > 0 else float("inf")
        self.postfix = ""

    def update(self, n: float = 1.0) -> None:
        self.n += n
        if self.n + 1e-12 * max(self.total, 1.0) >= self.next or self.n >= self.total:
            self._line()
            while self.next <= self.n + 1e-12 * max(self.total, 1.0):
                self.next += self.step

    def set_postfix(self, **kw: Any) -> None:
        self.postfix = " ".join(f"{k}={v}" for k, v in kw.items())

    def set_postfix_str(self, s: str) -> None:
        self.postfix = s

    def _line(self) -> None:
        elapsed = time.monotonic() - self.start
        done = min(self.n / self.total, 1.0) if self.total else 1.0
        here = self.n - self.n0
        left = elapsed * (self.total - self.n) / here if here > 0 else float("nan")
        post = f" {self.postfix}" if self.postfix else ""
        if self.cap:  # the total is a limit, not the length of the work: no share done, no time left
            self.file.write(f"{self.desc}: {self.n:.4g} {self.unit} (at most {self.total:.4g}), {elapsed:.1f} s elapsed{post}\n")
        else:
            n = f"{self.n:.4g}/{self.total:.4g} {self.unit}"
            self.file.write(f"{self.desc}: {100 * done:3.0f}% {n}, {elapsed:.1f} s elapsed, {left:.1f} s left{post}\n")
        self.file.flush()

    def close(self) -> None:
        if self.n < self.total:  # stopped early (a bed that came to rest): say where it ended
            self._line()


class Silent:
    def update(self, n: float = 1.0) -> None: ...
    def set_postfix(self, **kw: Any) -> None: ...
    def set_postfix_str(self, s: str) -> None: ...
    def close(self) -> None: ...


def bar(total: float, desc: str, unit: str, enabled: bool = True, initial: float = 0.0, bar_format: str | None = None,
        cap: bool = False):
    """A progress bar on a terminal, progress lines elsewhere, nothing when not enabled. With `cap`,
    `total` is a limit the work may stop well short of (a settle that ends at rest): no bar, share
    or time left are shown, only how far it got, the limit and the time it has taken."""
    if not enabled:
        return Silent()
    if sys.stderr.isatty():
        if cap:
            bar_format = "{desc}: {n:.3f} " + unit + f" (at most {total:.3f}), " + "{elapsed} elapsed{postfix}"  # tqdm puts ", " before a postfix
        kw = {"bar_format": bar_format} if bar_format else {}
        return tqdm(total=total, desc=desc, unit=unit, initial=initial, **kw)
    return LineProgress(total, desc, unit, initial=initial, cap=cap)

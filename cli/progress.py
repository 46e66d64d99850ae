"""Progress for long commands, on stderr: a tqdm bar on a terminal; elsewhere (a log file, CI)
one plain line every few seconds instead of thousands of carriage-return frames."""

from __future__ import annotations

import sys
import time


class LineProgress:
    """The part of tqdm's interface the commands use, printing ``desc: n/total unit (..%) k=v``
    at most every ``interval`` seconds and once at the end."""

    def __init__(self, total: int, desc: str, unit: str = "it", interval: float = 5.0, file=None) -> None:
        self.total, self.desc, self.unit, self.interval = total, desc, unit, interval
        self.file = file or sys.stderr
        self.n = 0
        self._postfix = ""
        self._start = self._last = time.monotonic()
        self._printed_n = -1

    def update(self, k: int = 1) -> None:
        self.n += k
        self.refresh()

    def set_postfix(self, ordered_dict=None, refresh: bool = True, **kwargs) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        self._postfix = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in items.items())
        if refresh:
            self.refresh()

    def set_postfix_str(self, text: str = "", refresh: bool = True) -> None:
        self._postfix = text
        if refresh:
            self.refresh()

    def refresh(self) -> None:
        now = time.monotonic()
        if now - self._last >= self.interval:
            self._print(now)

    def _print(self, now: float) -> None:
        self._last = now
        self._printed_n = self.n
        pct = f" ({100 * self.n / self.total:.0f} %)" if self.total else ""
        tail = f", {self._postfix}" if self._postfix else ""
        print(f"{self.desc}: {self.n}/{self.total or '?'} {self.unit}{pct}, {now - self._start:.0f} s{tail}",
              file=self.file, flush=True)

    def close(self) -> None:
        if self._printed_n != self.n:
            self._print(time.monotonic())

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def bar(total: int, desc: str, unit: str = "it"):
    """A progress object for ``total`` steps of ``desc``: tqdm on a terminal, LineProgress otherwise."""
    if not sys.stderr.isatty():
        return LineProgress(total, desc, unit)
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, mininterval=1.0)


def reporter(pbar, percent: bool = False, show_what: bool = False, follow_total: bool = False):
    """The ``progress(done, total, what)`` callback core's long functions take, driving ``pbar`` (None: a
    callback that does nothing, e.g. on the other ranks of a distributed run): ``percent`` shows done/total
    as a percentage of a 100-step bar, ``show_what`` puts ``what`` (a stage, the loss terms) beside it,
    ``follow_total`` takes the bar's total from the callback."""

    def progress(done: int, total: int, what: str = "") -> None:
        if pbar is None:
            return
        if follow_total:
            pbar.total = total
        pbar.n = int(100 * done / max(total, 1)) if percent else done
        if show_what and what:
            pbar.set_postfix_str(what, refresh=False)
        pbar.refresh()

    return progress

"""A tqdm progress bar for long commands (on stderr, quiet when not a terminal)."""

from __future__ import annotations

import sys


def bar(total: int, desc: str, unit: str = "it"):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True,
                mininterval=1.0, disable=None if sys.stderr.isatty() else False)

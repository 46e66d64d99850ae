"""The one progress convention of the core: a long computation takes ``progress(done, total,
what)`` and stops with :class:`Cancelled` when the callback returns True. The CLI shows it as a
bar (or one line every few seconds in a log), Blender as the status-bar progress with Esc."""

from __future__ import annotations

from collections.abc import Callable

from .errors import LatentHumanError

#: ``(done, total, what) -> True to cancel`` (None or False: go on)
Progress = Callable[[int, int, str], "bool | None"]


class Cancelled(LatentHumanError):
    """The progress callback asked to stop; nothing was written."""


def notify(progress: Progress | None, done: int, total: int, what: str = "") -> None:
    """Tell ``progress`` (if any); raise :class:`Cancelled` when it asks to stop."""
    if progress is not None and progress(done, total, what):
        raise Cancelled(f"{what or 'work'} cancelled")


def terms_text(terms: dict[str, float], keys: tuple[str, ...] | None = None) -> str:
    """Loss terms as the short text a progress line shows: ``total=0.0123 manifold=0.004``."""
    return " ".join(f"{k}={terms[k]:.3g}" for k in (keys or tuple(terms)) if k in terms)

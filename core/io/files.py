"""Files written so that a failure never leaves one that looks complete: every writer of the product
writes through :func:`atomic_path` (a ``.partial`` file renamed when complete, removed on failure);
.npz and JSON helpers on top of it; output folders checked for writing first; checksums."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..errors import UserInputError


@contextmanager
def atomic_path(path: str | Path, keep_suffix: bool = False) -> Iterator[Path]:
    """``with atomic_path(p) as tmp:`` write ``tmp``; it becomes ``p`` when the block ends, and is removed
    if the block fails. ``keep_suffix``: the temporary name ends with ``p``'s suffix (``x.partial.png``) for
    writers that choose the format by it (Blender's renderer and file saver, trimesh, matplotlib)."""
    path = Path(path)
    tmp = path.with_name(path.stem + ".partial" + path.suffix) if keep_suffix else path.with_name(path.name + ".partial")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_npz(path: str | Path, compressed: bool = False, **arrays: np.ndarray) -> None:
    """Write an .npz atomically (:func:`atomic_path`); an unwritable place is a UserInputError."""
    path = Path(path)
    try:
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            (np.savez_compressed if compressed else np.savez)(fh, **arrays)
    except OSError as exc:
        raise UserInputError(f"cannot write {path}: {exc.strerror}") from exc


def write_json(path: str | Path, obj: dict) -> None:
    """Write JSON atomically (:func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=1))


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def ensure_writable_dir(path: str | Path) -> Path:
    """Create ``path`` if needed and check that files can be written in it."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write_test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise UserInputError(f"cannot write to {out}: {exc.strerror}; choose another output folder") from exc
    return out

"""Files written so that a failure never leaves one that looks complete: .npz and JSON through a
``.partial`` file renamed when complete; output folders checked for writing first; checksums."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from ..errors import UserInputError


def write_npz(path: str | Path, **arrays: np.ndarray) -> None:
    """Write an .npz atomically: a ``.partial`` file renamed when complete, removed on failure,
    so a failed write never leaves a file that looks complete."""
    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise UserInputError(f"cannot write {path}: {exc.strerror}") from exc


def write_json(path: str | Path, obj: dict) -> None:
    """Write JSON atomically (a ``.partial`` file renamed when complete), as :func:`write_npz`."""
    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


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

"""Code files (.npz): what ``latenthuman fit`` writes, the add-on imports/exports and batch
rendering reads. Read with ``allow_pickle=False``; every array is checked for shape and finiteness.

Keys: ``format`` ("latenthuman-codes/1"), ``shape_code`` (64,), ``joints`` (24, 3) canonical
T-pose joints (m, project frame), optional ``joint_latent`` (32,), ``theta`` (24, 3),
``root`` (3,), ``source`` (str), ``checkpoint`` (str, the model's identifier).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UserInputError
from .files import file_sha256, write_npz

FORMAT = "latenthuman-codes/1"


@dataclass
class BodyCodes:
    shape_code: np.ndarray  #: (64,)
    joints: np.ndarray  #: (24, 3)
    joint_latent: np.ndarray | None = None  #: (32,)
    theta: np.ndarray | None = None  #: (24, 3)
    root: np.ndarray | None = None  #: (3,)
    source: str = ""
    checkpoint: str = ""

    @classmethod
    def of(cls, fitted, source: str) -> BodyCodes:
        """The codes of a fitted body: anything with ``shape_code``, ``joints``, ``joint_latent``, ``theta`` and ``root``
        (a scan fit's result, a body fitted to markers)."""
        return cls(shape_code=fitted.shape_code, joints=fitted.joints, joint_latent=fitted.joint_latent,
                   theta=fitted.theta, root=fitted.root, source=source)

    def validate(self, shape_dim: int = 64) -> BodyCodes:
        checks = [("shape_code", (shape_dim,)), ("joints", (24, 3)), ("joint_latent", (32,)), ("theta", (24, 3)),
                  ("root", (3,))]
        for name, shape in checks:
            v = getattr(self, name)
            if v is None:
                if name in ("shape_code", "joints"):
                    raise UserInputError(f"the code file has no '{name}'")
                continue
            v = np.asarray(v, dtype=np.float32)
            if v.shape != shape:
                raise UserInputError(f"'{name}' has shape {v.shape}, expected {shape}")
            if not np.isfinite(v).all():
                raise UserInputError(f"'{name}' contains NaN or infinite values")
            setattr(self, name, v)
        return self


def save_codes(path: str | Path, codes: BodyCodes, shape_dim: int = 64) -> None:
    codes.validate(shape_dim)
    path = Path(path)
    arrays = {"format": np.array(FORMAT), "shape_code": codes.shape_code, "joints": codes.joints,
              "source": np.array(codes.source), "checkpoint": np.array(codes.checkpoint)}
    for k in ("joint_latent", "theta", "root"):
        if getattr(codes, k) is not None:
            arrays[k] = getattr(codes, k)
    write_npz(path, **arrays)


def load_codes(path: str | Path, shape_dim: int = 64) -> BodyCodes:
    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"code file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            fmt = str(z["format"]) if "format" in z.files else None
            if fmt != FORMAT:
                raise UserInputError(f"{path.name}: not a LatentHuman code file (format {fmt!r}, expected {FORMAT!r})")
            get = {k: z[k] for k in z.files}
    except UserInputError:
        raise
    except Exception as exc:  # zipfile.BadZipFile, OSError, ValueError ...: a damaged file of any kind
        raise UserInputError(f"{path.name} is not a readable .npz code file ({type(exc).__name__}: {exc})") from exc
    codes = BodyCodes(
        shape_code=get["shape_code"], joints=get["joints"], joint_latent=get.get("joint_latent"),
        theta=get.get("theta"), root=get.get("root"), source=str(get.get("source", "")),
        checkpoint=str(get.get("checkpoint", "")),
    )
    try:
        return codes.validate(shape_dim)
    except UserInputError as exc:
        raise UserInputError(f"{path.name}: {exc}") from exc


def checkpoint_id(path: str | Path) -> str:
    """A short identifier of a model file (first 12 hex digits of its SHA-256)."""
    return file_sha256(path)[:12]

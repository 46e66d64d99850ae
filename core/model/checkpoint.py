"""Model files: safetensors tensors + a JSON header (format version, configs, training facts).

Loading never unpickles: safetensors holds only tensors, the header is JSON. A checkpoint of
another format version, a truncated file or a file that is not a checkpoint raises
:class:`UserInputError` naming the file and what is wrong.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from ..errors import UserInputError
from ..io.files import atomic_path

FORMAT = "latenthuman-model/1"
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[2] / "weights" / "latenthuman.safetensors"


def save_checkpoint(path: str | Path, tensors: dict[str, torch.Tensor], header: dict) -> None:
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"format": FORMAT, "header": json.dumps(header)}
    with atomic_path(path) as tmp:
        save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(tmp), metadata=meta)


def load_checkpoint(path: str | Path | None = None) -> tuple[dict[str, torch.Tensor], dict]:
    """(tensors, header) of a model file; ``None`` loads the shipped checkpoint."""
    from safetensors import SafetensorError, safe_open

    path = Path(path) if path is not None else DEFAULT_CHECKPOINT
    if not path.exists():
        raise UserInputError(f"checkpoint {path} does not exist")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            fmt = meta.get("format")
            if fmt != FORMAT:
                raise UserInputError(
                    f"{path}: checkpoint format {fmt!r}, this version reads {FORMAT!r}; "
                    "retrain or use a checkpoint made for this version"
                )
            tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safe_open API)
        header = json.loads(meta["header"])
    except (SafetensorError, OSError, json.JSONDecodeError, KeyError, ValueError) as exc:
        if isinstance(exc, UserInputError):
            raise
        raise UserInputError(f"{path} is not a LatentHuman checkpoint or is damaged ({exc})") from exc
    return tensors, header

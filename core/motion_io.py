"""AMASS-style motion files (.npz: ``poses`` (T, 72 | 156 | 165), ``trans``, ``mocap_framerate``
or ``mocap_frame_rate``), read without unpickling."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import UserInputError


def read_amass(path: str) -> tuple[np.ndarray, np.ndarray, float]:
    """(SMPL-frame poses (T, 24, 3), trans (T, 3), fps) from an AMASS-style .npz."""
    p = Path(path)
    if not p.is_file():
        raise UserInputError(f"{path} does not exist")
    try:
        with np.load(p, allow_pickle=False) as z:
            files = set(z.files)
            if "poses" not in files:
                raise UserInputError(f"{p.name} has no 'poses' array (not an AMASS-style motion)")
            poses = np.asarray(z["poses"], dtype=np.float64)
            trans = np.asarray(z["trans"], dtype=np.float64) if "trans" in files else np.zeros((len(poses), 3))
            fps_key = next((k for k in ("mocap_framerate", "mocap_frame_rate") if k in files), None)
            fps = float(z[fps_key]) if fps_key else 30.0
    except UserInputError:
        raise
    except Exception as exc:  # zipfile.BadZipFile, OSError, ValueError ...: a damaged file of any kind
        raise UserInputError(f"{p.name} is not a readable .npz file ({type(exc).__name__}: {exc})") from exc
    if poses.ndim != 2 or poses.shape[1] not in (72, 156, 165) or len(poses) == 0:
        raise UserInputError(f"{p.name}: 'poses' has shape {poses.shape}; expected (T, 72) or (T, 156)")
    if trans.shape != (len(poses), 3):
        raise UserInputError(f"{p.name}: 'trans' has shape {trans.shape}; expected ({len(poses)}, 3)")
    if not (np.isfinite(poses).all() and np.isfinite(trans).all()) or fps <= 0:
        raise UserInputError(f"{p.name} holds NaN/inf values or a non-positive frame rate")
    body = poses[:, :66].reshape(-1, 22, 3)
    hands = np.zeros((len(poses), 2, 3))
    if poses.shape[1] == 72:
        hands = poses[:, 66:72].reshape(-1, 2, 3)
    return np.concatenate([body, hands], axis=1), trans, fps

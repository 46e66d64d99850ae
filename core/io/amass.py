"""AMASS-style motion files (.npz: ``poses`` (T, 72 | 156 | 165), ``trans``, ``mocap_framerate``
or ``mocap_frame_rate``): the one reader (without unpickling) and the one writer (from the
project frame, through :mod:`.frames`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import UserInputError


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


def write_amass(path, theta: np.ndarray, root: np.ndarray, fps: float, **extra: np.ndarray) -> None:
    """Write project-frame motion - ``theta`` (T, 24, 3) local axis-angles, ``root`` (T, 3) pelvis
    positions in metres - as an AMASS-style .npz: SMPL-frame ``poses`` (T, 72), ``trans`` (T, 3)
    and ``mocap_framerate``, plus ``extra`` arrays (a shape code, residuals), written atomically."""
    import torch

    from .files import write_npz
    from .frames import project_pose_to_smpl, root_to_amass_trans

    theta = np.asarray(theta, dtype=np.float64)
    root = np.asarray(root, dtype=np.float64)
    if theta.ndim != 3 or theta.shape[1:] != (24, 3) or root.shape != (len(theta), 3):
        raise UserInputError(f"a motion is theta (T, 24, 3) and root (T, 3); got {theta.shape} and {root.shape}")
    smpl = project_pose_to_smpl(torch.from_numpy(theta), world="amass")
    trans = root_to_amass_trans(torch.from_numpy(root), smpl).numpy()
    write_npz(path, poses=smpl.numpy().reshape(len(theta), 72).astype(np.float32), trans=trans.astype(np.float32),
              mocap_framerate=np.float32(fps), **extra)

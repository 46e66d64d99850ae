"""Track Sequence as functions (the operator, the benchmark): the work of tracking clouds with a body's shape, and
the motion keyed on its armature with each frame's residual."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.io.codes import BodyCodes
from . import bodies
from .model_cache import get_bundle


def tracking_job(context, arm, clouds: list, pose_space: str = "direct"):
    """World-space ``clouds`` (None: a frame without points) -> work(progress) -> TrackResult, in the armature's
    space (metres for the model) from its current pose, with its shape kept. ``work`` touches no Blender data."""
    from ..core.fitting.config import TrackConfig
    from ..core.fitting.track import depth_camera_config, prepare_frames, room_floor, sequence_room, track

    room = sequence_room(clouds)
    clouds, depth = prepare_frames(clouds, room=room)  # a depth camera's frames: the person's points (the room removed)
    inv = np.linalg.inv(np.array(arm.matrix_world))
    local = [None if c is None else c @ inv[:3, :3].T + inv[:3, 3] for c in clouds]
    codes = bodies.codes_of(arm)
    theta0, root0 = bodies.read_theta(arm)
    bundle = get_bundle(context)
    cfg = depth_camera_config(pose_space=pose_space) if depth else TrackConfig(pose_space=pose_space)
    floor = room_floor(room) if depth else None
    if floor is not None:  # the floor's plane in the armature's space, as the frames are (a rigid or uniformly scaled map)
        n = inv[:3, :3] @ floor[0]
        n = n / np.linalg.norm(n)
        floor = (n, float(n @ (inv[:3, :3] @ (floor[0] * floor[1]) + inv[:3, 3])))
    return lambda progress: track(bundle, local, codes.shape_code, codes.joints, cfg, init_theta=theta0,
                                  init_root=root0, progress=progress, floor=floor)


@dataclass
class MarkerWork:
    """What Track Sequence's marker work gives: the motion and, when the body was fitted to the markers first, that
    body (core.fitting.marker_body.MarkerBody) and its verdict."""

    track: object  #: core.fitting.markers.MarkerTrackResult, in the armature's space
    body: object | None = None
    codes: BodyCodes | None = None  #: the body's codes for the armature (``body``'s)
    verdict: str = ""


def markers_job(context, arm, path, fit_body: bool = False):
    """A marker file's optical markers (world coordinates) -> work(progress) -> :class:`MarkerWork` in the armature's
    space: tracked with the body's shape kept (core/fitting/markers.py; the first frame's pose is searched from the
    markers), or, with ``fit_body``, with a shape and skeleton fitted to the markers first
    (core/fitting/marker_body.py; the armature takes it when the work is done)."""
    from ..core.fitting.marker_body import fit_marker_body
    from ..core.fitting.markers import MarkerConfig, track_markers
    from ..core.io.markers import read_markers

    data = read_markers(path)
    inv = np.linalg.inv(np.array(arm.matrix_world))
    local = data.markers @ inv[:3, :3].T + inv[:3, 3]  # read_markers gives (frames, markers, 3)
    codes = bodies.codes_of(arm)
    bundle = get_bundle(context)
    cfg = MarkerConfig()

    def work(progress) -> MarkerWork:
        if not fit_body:
            return MarkerWork(track_markers(bundle, local, codes.shape_code, codes.joints, cfg, progress=progress))
        # the body's fit is most of the work: two thirds of the bar, the tracking the last third
        body = fit_marker_body(bundle, local, cfg, progress=lambda d, t, w="": progress(2 * d, 3 * max(t, 1), w)
                               if progress else None)
        fitted = BodyCodes.of(body, f"markers:{Path(path).name}").validate()
        track = track_markers(bundle, local, fitted.shape_code, fitted.joints, cfg,
                              progress=lambda d, t, w="": progress(2 * t + d, 3 * max(t, 1), w) if progress else None)
        verdict = body.describe(cfg.offset_m, cfg.poor_body_m, local.shape[1], len(local), data.units,
                                "the file's units (C3D: POINT:UNITS)")
        return MarkerWork(track, body, fitted, verdict)

    return work


def key_tracking(arm, res, start: int, action_name: str = "tracked") -> tuple[str, bool]:
    """The tracked motion keyed on ``arm`` from frame ``start``, each frame's residual on the action:
    (the report line, whether it needs attention: skipped frames)."""
    action = bodies.key_motion(arm, res.theta, res.root, start, action_name)
    residual_mm = np.asarray(res.residual_m) * 1000
    action["latenthuman_residual_mm"] = [float(v) for v in np.nan_to_num(residual_mm, nan=-1.0)]
    ok = residual_mm[np.isfinite(residual_mm)]
    msg = (f"Tracked {len(residual_mm)} frames onto {arm.name} ('{action.name}') at {res.fps:.2f} frames/s "
           f"({res.threads_chosen}); "
           f"residual mean {ok.mean():.1f} mm, worst {ok.max():.1f} mm (frame {start + int(np.nanargmax(residual_mm))})")
    if res.skipped:
        return msg + f"; skipped frames (too few points): {[start + i for i in res.skipped]}", True
    return msg, False

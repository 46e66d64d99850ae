"""Many clips onto one character: each BVH/FBX clip imported with Blender's importer, retargeted
(:func:`.retarget.retarget_onto`), baked into its own action and removed again; optionally the
actions stacked as NLA strips. The Retarget operator's folder mode and ``latenthuman retarget``
both run :func:`retarget_clips`."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import bpy

from ..core.errors import UserInputError
from . import armature_io
from .retarget import retarget_onto, summary_text

_IMPORTED = ("objects", "armatures", "actions", "meshes", "materials")


def import_clip(path: Path) -> tuple[bpy.types.Object, list]:
    """Import a BVH or FBX clip with Blender's importer into the current scene: (its armature,
    every data-block the import made, to remove afterwards). Keys land on the scene's frame rate."""
    suffix = path.suffix.lower()
    before = {c: set(getattr(bpy.data, c)) for c in _IMPORTED}
    try:
        if suffix == ".bvh":
            bpy.ops.import_anim.bvh(filepath=str(path), update_scene_fps=False, update_scene_duration=False,
                                    use_fps_scale=True)
        elif suffix == ".fbx":
            bpy.ops.import_scene.fbx(filepath=str(path))
        else:
            raise UserInputError(f"{path.name}: not a BVH or FBX file")
    except RuntimeError as exc:  # the importer's own failure: a damaged or foreign file
        last = [ln.strip() for ln in str(exc).splitlines() if ln.strip()][-2:]
        raise UserInputError(f"{path.name}: Blender's importer could not read it ({' '.join(last)[:160]})") from None
    finally:
        made = [d for c, old in before.items() for d in getattr(bpy.data, c) if d not in old]
        if sys.exc_info()[0] is not None:
            remove_data(made)
    arms = [d for d in made if isinstance(d, bpy.types.Object) and d.type == "ARMATURE"]
    if not arms:
        remove_data(made)
        raise UserInputError(f"{path.name} holds no armature")
    return max(arms, key=lambda o: len(o.data.bones)), made


def remove_data(blocks: list) -> None:
    """Remove data-blocks an import made (objects before the data they use)."""
    kinds = (("objects", bpy.types.Object), ("armatures", bpy.types.Armature), ("actions", bpy.types.Action),
             ("meshes", bpy.types.Mesh), ("materials", bpy.types.Material))
    for coll, cls in kinds:
        for d in blocks:
            try:
                if isinstance(d, cls):
                    getattr(bpy.data, coll).remove(d)
            except (ReferenceError, RuntimeError):
                pass


def clip_files(directory: str) -> list[Path]:
    folder = Path(bpy.path.abspath(directory))
    if not folder.is_dir():
        raise UserInputError(f"{folder} is not a folder of BVH/FBX clips")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".bvh", ".fbx"))
    if not files:
        raise UserInputError(f"{folder} holds no .bvh or .fbx clips")
    return files


def stack_nla(target: bpy.types.Object, actions: list, gap: int = 10) -> None:
    """One NLA track per clip, the strips one after another, so the clips play in sequence."""
    ad = target.animation_data_create()
    start = bpy.context.scene.frame_start
    for action in actions:
        track = ad.nla_tracks.new()
        track.name = action.name
        strip = track.strips.new(action.name, int(start), action)
        start = strip.frame_end + gap
    ad.action = None


def retarget_clips(target: bpy.types.Object, files: list[Path], options: dict,
                   on_progress: Callable[[int, int, str], None] | None = None) -> tuple[list[tuple[str, dict]], list[str]]:
    """Retarget every clip onto ``target``, one action each (``options``: retarget_onto's keywords):
    ([(clip name, summary)], [clips skipped, with why]). A clip that cannot be read or has no
    animation is skipped and reported; nothing of it stays in the file."""
    done, skipped = [], []
    for k, path in enumerate(files):
        made = []
        try:
            source, made = import_clip(path)
            rng = armature_io.action_frame_range(source)
            if rng is None:
                raise UserInputError(f"{path.name} has no animation")
            done.append((path.name, retarget_onto(source, target, rng[0], rng[1], name=f"{path.stem}->{target.name}",
                                                  **options)))
        except UserInputError as exc:
            skipped.append(f"{path.name} ({exc})")
        finally:
            remove_data(made)
        if on_progress is not None:
            on_progress(k + 1, len(files), path.name)
    return done, skipped


def batch_text(target: bpy.types.Object, done: list[tuple[str, dict]], skipped: list[str], nla: bool) -> str:
    """The report of a batch: one clip's own summary, or what the clips have in common."""
    if len(done) == 1 and not skipped:
        name, s = done[0]
        return summary_text(s, name, target.name)
    checks = [s["check"]["median_deg"] for _, s in done if "check" in s]
    floor = [s["floor_error_m"] for _, s in done if "floor_error_m" in s]
    msg = (f"Retargeted {len(done)} clips onto {target.name} ({done[0][1]['kind']}): "
           f"{', '.join(s['action'] for _, s in done)}")
    if checks:
        msg += f"; bones within {max(checks):.1f} deg median in Blender's evaluation"
    if floor:
        msg += f"; feet within {100 * max(floor):.1f} cm of the source's contacts"
    warned = [f"{name}: {'; '.join(s['skin']['warnings'])}" for name, s in done if s.get("skin", {}).get("warnings")]
    if warned:
        msg += ". WARNING (skin): " + " | ".join(warned)
    if nla and len(done) > 1:
        msg += "; stacked as NLA strips"
    if skipped:
        msg += f"; skipped: {'; '.join(skipped)}"
    return msg


def needs_attention(done: list[tuple[str, dict]], skipped: list[str]) -> bool:
    """Whether the report is a warning: clips skipped, joints unmapped, or the skin torn, sinking or floating."""
    return bool(skipped) or any(s["unmapped"] or s.get("skin", {}).get("warnings") for _, s in done)

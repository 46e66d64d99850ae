"""The add-on's data schema, saved in the .blend: per-object body settings and per-scene tool
settings. ``blender/`` owns it (its modules read ``obj.latenthuman`` and ``scene.latenthuman``);
the registration package only calls :func:`register` first and :func:`unregister` last.

Shape codes themselves are stored as ID properties on the body's armature (arrays of any
length, saved with the file); these property groups hold the small, typed settings.
"""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, IntProperty, PointerProperty, StringProperty

from .bodies import TOPOLOGIES


class LatentHumanBoneMapItem(bpy.types.PropertyGroup):
    """One row of an armature's bone map: an SMPL joint and the rig's bone that plays it."""

    joint: StringProperty(name="Joint")  # type: ignore[valid-type]
    bone: StringProperty(name="Bone", description="The rig's bone for this SMPL joint (empty: not mapped)")  # type: ignore[valid-type]


class LatentHumanBodyProperties(bpy.types.PropertyGroup):
    """Marks an armature as a LatentHuman body and says where its codes came from."""

    is_body: BoolProperty(name="Is LatentHuman Body", default=False)  # type: ignore[valid-type]
    source: StringProperty(  # type: ignore[valid-type]
        name="Source", description="How the shape was made (mean, random, identity, fit, file)"
    )
    checkpoint_id: StringProperty(  # type: ignore[valid-type]
        name="Checkpoint", description="Identifier of the model the codes belong to"
    )
    bone_map: CollectionProperty(type=LatentHumanBoneMapItem)  # type: ignore[valid-type]


class LatentHumanSceneProperties(bpy.types.PropertyGroup):
    """Tool settings shown in the N-panel."""

    resolution: IntProperty(  # type: ignore[valid-type]
        name="Resolution",
        description="Marching-cubes grid resolution for body meshes",
        default=128,
        min=16,
        max=1024,
    )
    shape_source: EnumProperty(  # type: ignore[valid-type]
        name="Shape",
        items=(
            ("MEAN", "Mean", "The mean shape"),
            ("RANDOM", "Random", "A random sample of the shape space"),
            ("IDENTITY", "Training identity", "One of the model's training identities"),
            ("FILE", "Code file", "A .npz code file written by 'latenthuman fit'"),
        ),
        default="MEAN",
    )
    body_mesh: EnumProperty(  # type: ignore[valid-type]
        name="Body Mesh", items=TOPOLOGIES, default="TEMPLATE",
    )
    heat_map: BoolProperty(  # type: ignore[valid-type]
        name="Distance Heat-map",
        description="Colour the scan by its distance to the fitted body",
        default=True,
    )


CLASSES: tuple[type, ...] = (LatentHumanBoneMapItem, LatentHumanBodyProperties, LatentHumanSceneProperties)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.latenthuman = PointerProperty(type=LatentHumanBodyProperties)
    bpy.types.Scene.latenthuman = PointerProperty(type=LatentHumanSceneProperties)


def unregister() -> None:
    del bpy.types.Scene.latenthuman
    del bpy.types.Object.latenthuman
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)


class registered:  # noqa: N801 (used as a context manager, like contextlib's)
    """``with schema.registered():`` the schema for a script or CLI command that uses blender/ without
    the add-on (``latenthuman retarget`` headless); a no-op inside a Blender whose extension has it."""

    def __enter__(self):
        self._mine = not hasattr(bpy.types.Object, "latenthuman")
        if self._mine:
            register()
        return self

    def __exit__(self, *exc) -> None:
        if self._mine:
            unregister()

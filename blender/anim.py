"""Writing and reading actions on every Blender the manifest promises (4.2 LTS to 5.x).

Blender 4.4 introduced slotted (layered) actions: F-curves live in a channelbag per slot, in a
strip of a layer; 5.0 removed the old ``Action.fcurves`` and added helpers in
``bpy_extras.anim_utils``. Blender 4.2-4.3 have only ``Action.fcurves`` and ``action.groups``.
Everything else in the add-on goes through this module, which picks the API by what the running
Blender has (feature detection, never version strings):

* :func:`new_action` -> (action, slot or None, curves), where ``curves`` has
  ``new(path, index=, group_name=)`` and iterates over the F-curves, on every version;
* :func:`curves_of` -> the F-curves an object's assigned action plays for it (or None);
* :func:`assign` puts the action (and its slot, where slots exist) on the object.
"""

from __future__ import annotations

import bpy

#: slotted actions exist (Blender 4.4+)
SLOTTED = "slots" in bpy.types.Action.bl_rna.properties


class _Legacy:
    """``Action.fcurves`` seen through the channelbag interface (Blender 4.2-4.3)."""

    def __init__(self, action: bpy.types.Action) -> None:
        self._action = action

    @property
    def fcurves(self) -> _Legacy:
        return self

    def new(self, path: str, index: int = 0, group_name: str = ""):
        return self._action.fcurves.new(path, index=index, action_group=group_name)

    def __iter__(self):
        return iter(self._action.fcurves)

    def __len__(self) -> int:
        return len(self._action.fcurves)

    def __getitem__(self, i):
        return self._action.fcurves[i]


def _ensure_channelbag(action: bpy.types.Action, slot):
    try:  # Blender 5.0+
        from bpy_extras.anim_utils import action_ensure_channelbag_for_slot

        return action_ensure_channelbag_for_slot(action, slot)
    except ImportError:  # 4.4-4.5: one layer, one keyframe strip, its channelbag for the slot
        layer = action.layers[0] if len(action.layers) else action.layers.new("Layer")
        strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type="KEYFRAME")
        bag = strip.channelbag(slot)
        return bag if bag is not None else strip.channelbags.new(slot)


def new_action(obj: bpy.types.Object, name: str):
    """A new Action for ``obj`` (not yet assigned): (action, slot or None, channelbag-like)."""
    action = bpy.data.actions.new(name)
    if not SLOTTED:
        action.id_root = "OBJECT"
        return action, None, _Legacy(action)
    slot = action.slots.new(id_type="OBJECT", name=obj.name)
    return action, slot, _ensure_channelbag(action, slot)


def assign(obj: bpy.types.Object, action: bpy.types.Action, slot=None) -> None:
    ad = obj.animation_data_create()
    ad.action = action
    if SLOTTED and slot is not None:
        ad.action_slot = slot


def curves_of(obj: bpy.types.Object):
    """The F-curves the object's assigned action plays for it (channelbag-like), or None."""
    ad = obj.animation_data
    if ad is None or ad.action is None:
        return None
    if not SLOTTED:
        return _Legacy(ad.action)
    slot = ad.action_slot
    if slot is None:
        return None
    try:  # Blender 5.0+
        from bpy_extras.anim_utils import action_get_channelbag_for_slot

        return action_get_channelbag_for_slot(ad.action, slot)
    except ImportError:
        for layer in ad.action.layers:
            for strip in layer.strips:
                bag = strip.channelbag(slot)
                if bag is not None:
                    return bag
        return None


def new_fcurve(curves, path: str, index: int, group: str):
    """An F-curve in ``curves`` (what :func:`new_action` returned), in the channel group ``group``:
    Blender 5.0's ``fcurves.new(..., group_name=)``, 4.4-4.5's ``fcurves.new`` then the group set
    from ``groups``, 4.2-4.3's ``Action.fcurves.new(..., action_group=)``."""
    try:
        return curves.fcurves.new(path, index=index, group_name=group)
    except TypeError:  # 4.4-4.5 channelbags: no group argument
        fc = curves.fcurves.new(path, index=index)
        grp = curves.groups.get(group) or curves.groups.new(group)
        fc.group = grp
        return fc


def add_slot(action: bpy.types.Action, obj: bpy.types.Object):
    """A slot for ``obj`` on an existing action (None where actions have no slots)."""
    return action.slots.new(id_type="OBJECT", name=obj.name) if SLOTTED else None


__all__ = ["SLOTTED", "new_action", "assign", "curves_of", "add_slot", "new_fcurve"]

"""Actions and their F-curves, through the legacy list (Blender < 4.4) or the slot's channelbag (4.4+, the only
way in 5.0), and the add-on's error type."""

import bpy

LAYERED = bpy.app.version >= (4, 4, 0)  # actions with slots and layers (4.4); action.fcurves gone in 5.0


class AddonError(Exception):
    """A one-line message for the operator's report, naming the bone, frame or setting at fault."""


def action_slot(obj, action):
    """The slot ``obj`` uses of ``action`` (4.4+), else None."""
    if not LAYERED:
        return None
    ad = obj.animation_data
    if ad is not None and ad.action == action and ad.action_slot is not None:
        return ad.action_slot
    slots = [s for s in action.slots if s.target_id_type in ("OBJECT", "UNSPECIFIED")]
    return slots[0] if slots else None


def fcurves(action, slot=None) -> list:
    if not LAYERED:
        return list(action.fcurves)
    from bpy_extras import anim_utils

    if slot is None:
        return []
    bag = anim_utils.action_get_channelbag_for_slot(action, slot)
    return list(bag.fcurves) if bag is not None else []


def new_action(obj, name: str):
    """A new action (fake user: it stays in the file when another is shown) assigned to ``obj``, and a function
    ``(data_path, index, group) -> FCurve`` that makes its F-curves."""
    action = bpy.data.actions.new(name)
    action.use_fake_user = True
    if obj.animation_data is None:
        obj.animation_data_create()
    obj.animation_data.action = action
    if not LAYERED:
        return action, lambda path, i, group: action.fcurves.new(path, index=i, action_group=group)
    from bpy_extras import anim_utils

    groups = {}

    def new_fcurve(path, i, group):
        # Makes the layer, strip and slot on first use and assigns the slot (4.4+).
        fc = action.fcurve_ensure_for_datablock(obj, path, index=i)
        if group not in groups:
            bag = anim_utils.action_get_channelbag_for_slot(action, obj.animation_data.action_slot)
            groups[group] = bag.groups.new(group)
        fc.group = groups[group]
        return fc

    return action, new_fcurve


def bone_path(bone: str, prop: str) -> str:
    return f'pose.bones["{bpy.utils.escape_identifier(bone)}"].{prop}'


class Curves:
    """An action's F-curves by (data path, index)."""

    def __init__(self, action, slot=None):
        self.action = action
        self.by_key = {(fc.data_path, fc.array_index): fc for fc in fcurves(action, slot)}

    def value(self, bone, prop, i, frame, default):
        fc = self.by_key.get((bone_path(bone, prop), i))
        return fc.evaluate(frame) if fc is not None else default

    def keyed_frames(self, bones) -> list:
        prefixes = tuple(bone_path(b, "") for b in bones)
        return sorted({int(round(k.co.x)) for (p, _), fc in self.by_key.items() if p.startswith(prefixes)
                       for k in fc.keyframe_points})

    def has(self, bone, prop) -> bool:
        return any((bone_path(bone, prop), i) in self.by_key for i in range(4))

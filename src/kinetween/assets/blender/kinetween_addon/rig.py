"""An armature and its actions <-> BVH text on the model's skeleton, in pure Python (mathutils).

Conventions (those of kinetween's files and of ``export_poses.py``): Y up, a Blender world point (x, y, z) is the
BVH point (x, z, -y); lengths are Blender units times ``scale`` (1 for an armature imported from kinetween's BVH
at scale 1, where a unit is a centimetre). A BVH joint's rotation is the rotation that takes the rest pose to
the pose, in world axes relative to its parent's, which is what Blender's BVH importer makes of it: the world
rotation of bone j is ``G_j = P_j R_j^-1`` (pose matrix times the inverse rest matrix, both in world space).

Poses are read from the action's F-curves and forward kinematics done here (``Matrix`` products on the bones'
rest matrices), not from the evaluated scene, so nothing in the scene changes (no frame changes, no mode
switches) and an action that is not assigned (an NLA strip's) reads the same. Constraints, drivers and bones that
do not inherit rotation are not evaluated.
"""

import math

import bpy
from mathutils import Euler, Matrix, Quaternion, Vector

LAYERED = bpy.app.version >= (4, 4, 0)  # actions with slots and layers (4.4); action.fcurves gone in 5.0
TO_Y_UP = Matrix(((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)))  # Blender (x, y, z) -> (x, z, -y)
FROM_Y_UP = TO_Y_UP.transposed()
CHANNELS = "Xposition Yposition Zposition Zrotation Xrotation Yrotation"
_AXES = {"X": Vector((1, 0, 0)), "Y": Vector((0, 1, 0)), "Z": Vector((0, 0, 1))}


class AddonError(Exception):
    """A one-line message for the operator's report, naming the bone, frame or setting at fault."""


# --- actions: F-curves through the legacy list (< 4.4) or the slot's channelbag (4.4+, the only way in 5.0) ----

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


def _path(bone: str, prop: str) -> str:
    return f'pose.bones["{bpy.utils.escape_identifier(bone)}"].{prop}'


class Curves:
    """An action's F-curves by (data path, index)."""

    def __init__(self, action, slot=None):
        self.action = action
        self.by_key = {(fc.data_path, fc.array_index): fc for fc in fcurves(action, slot)}

    def value(self, bone, prop, i, frame, default):
        fc = self.by_key.get((_path(bone, prop), i))
        return fc.evaluate(frame) if fc is not None else default

    def keyed_frames(self, bones) -> list:
        prefixes = tuple(_path(b, "") for b in bones)
        return sorted({int(round(k.co.x)) for (p, _), fc in self.by_key.items() if p.startswith(prefixes)
                       for k in fc.keyframe_points})

    def has(self, bone, prop) -> bool:
        return any((_path(bone, prop), i) in self.by_key for i in range(4))


# --- the rig on the model's skeleton ------------------------------------------------------------------------

def _unit(m) -> Matrix:
    """The rotation of a 3x3 or 4x4 matrix (columns normalised: an object's uniform scale removed)."""
    return m.to_3x3().normalized()


class Rig:
    """Armature object ``obj`` mapped to the model's ``skeleton`` ({names, parents, trajectory_joint}); ``table``
    maps model joint names to bone names (missing or empty: the same name). Raises AddonError naming every joint
    without a bone, a bone mapped twice, or a bone whose parent is not its joint's parent's bone."""

    def __init__(self, obj, skeleton: dict, table: dict, scale: float):
        self.obj, self.scale = obj, float(scale)
        self.names, self.parents = list(skeleton["names"]), list(skeleton["parents"])
        self.trajectory = int(skeleton.get("trajectory_joint", 0))
        bones = obj.data.bones
        self.bones = [table.get(n) or n for n in self.names]
        missing = [n if b == n else f"{n} (mapped to {b})" for n, b in zip(self.names, self.bones) if b not in bones]
        if missing:
            extra = [b.name for b in bones if b.name not in self.bones]
            listed = ", ".join(missing[:8]) + (f" and {len(missing) - 8} more" if len(missing) > 8 else "")
            hint = f"; its bones not in the model: {', '.join(extra[:6])}{' ...' if len(extra) > 6 else ''}" \
                if extra else ""
            raise AddonError(f"{obj.name}: {len(missing)} of the model's {len(self.names)} joints have no bone: "
                             f"{listed}{hint} (map them under Bone mapping)")
        seen = {}
        for n, b in zip(self.names, self.bones):
            if b in seen:
                raise AddonError(f"{obj.name}: bone {b} is mapped to two joints, {seen[b]} and {n}")
            seen[b] = n
        for j, (n, b) in enumerate(zip(self.names, self.bones)):
            parent = bones[b].parent
            want = self.bones[self.parents[j]] if self.parents[j] >= 0 else None
            if (parent.name if parent else None) != want:
                raise AddonError(f"{obj.name}: bone {b} (joint {n}) is parented to "
                                 f"{parent.name if parent else 'nothing'}; the model's skeleton has it under "
                                 f"{self.names[self.parents[j]] if want else 'nothing'}"
                                 f"{f' (bone {want})' if want and want != self.names[self.parents[j]] else ''}")
        self.rest = [bones[b].matrix_local.copy() for b in self.bones]  # armature space, rest pose
        self.world = obj.matrix_world.copy()
        self.world_rot = _unit(self.world)

    # Blender -> kinetween

    def pose_matrices(self, curves: Curves, frame: float) -> list:
        """Armature-space pose matrix of each joint's bone at ``frame``, from ``curves`` (forward kinematics on
        the rest matrices and the F-curves' local transforms)."""
        out = []
        for j, b in enumerate(self.bones):
            pb = self.obj.pose.bones[b]
            loc = Vector([curves.value(b, "location", i, frame, pb.location[i]) for i in range(3)])
            if pb.rotation_mode == "QUATERNION":
                rot = Quaternion([curves.value(b, "rotation_quaternion", i, frame, pb.rotation_quaternion[i])
                                  for i in range(4)]).normalized()
            elif pb.rotation_mode == "AXIS_ANGLE":
                a = [curves.value(b, "rotation_axis_angle", i, frame, pb.rotation_axis_angle[i]) for i in range(4)]
                rot = Quaternion(Vector(a[1:]), a[0])
            else:
                rot = Euler([curves.value(b, "rotation_euler", i, frame, pb.rotation_euler[i]) for i in range(3)],
                            pb.rotation_mode).to_quaternion()
            scl = Vector([curves.value(b, "scale", i, frame, pb.scale[i]) for i in range(3)])
            basis = Matrix.LocRotScale(loc, rot, scl)
            p = self.parents[j]
            out.append(self.rest[j] @ basis if p < 0 else out[p] @ (self.rest[p].inverted() @ self.rest[j]) @ basis)
        return out

    def _world(self, pose: list) -> tuple:
        """(world rotation G_j in Y-up axes, joint position in Y-up world and kinetween units) of each joint."""
        rots, pos = [], []
        for j, m in enumerate(pose):
            g = self.world_rot @ _unit(m) @ (self.world_rot @ _unit(self.rest[j])).inverted()
            rots.append(TO_Y_UP @ g @ FROM_Y_UP)
            pos.append(TO_Y_UP @ (self.world @ m.translation) * self.scale)
        return rots, pos

    def bvh_text(self, poses: list, fps: float) -> str:
        """A BVH of the model's joints (6 channels each, Y up) with one frame per armature-space pose list."""
        rest_rots, rest_pos = self._world(self.rest)
        children = [[] for _ in self.names]
        for j, p in enumerate(self.parents):
            if p >= 0:
                children[p].append(j)
        lines = ["HIERARCHY"]

        def joint(j, depth):
            pad = "\t" * depth
            p = self.parents[j]
            off = rest_pos[j] - rest_pos[p] if p >= 0 else rest_pos[j]
            lines.append(f"{pad}{'ROOT' if p < 0 else 'JOINT'} {self.names[j]}")
            lines.append(f"{pad}{{")
            lines.append(f"{pad}\tOFFSET {off.x:.9f} {off.y:.9f} {off.z:.9f}")
            lines.append(f"{pad}\tCHANNELS 6 {CHANNELS}")
            for c in children[j]:
                joint(c, depth + 1)
            if not children[j]:
                bone = self.obj.data.bones[self.bones[j]]
                tip = TO_Y_UP @ (self.world_rot @ (bone.tail_local - bone.head_local)) * self.scale
                lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{",
                              f"{pad}\t\tOFFSET {tip.x:.9f} {tip.y:.9f} {tip.z:.9f}", f"{pad}\t}}"])
            lines.append(f"{pad}}}")

        for j, p in enumerate(self.parents):
            if p < 0:
                joint(j, 0)
        lines += ["MOTION", f"Frames: {len(poses)}", f"Frame Time: {1.0 / fps:.9f}"]
        for pose in poses:
            rots, pos = self._world(pose)
            values = []
            for j, p in enumerate(self.parents):
                local = rots[p].transposed() @ rots[j] if p >= 0 else rots[j]
                t = rots[p].transposed() @ (pos[j] - pos[p]) if p >= 0 else pos[j]
                e = local.to_euler("YXZ")  # R = Rz Rx Ry: the channels' order Zrotation Xrotation Yrotation
                values += [t.x, t.y, t.z, math.degrees(e.z), math.degrees(e.x), math.degrees(e.y)]
            lines.append(" ".join(f"{v:.9f}" for v in values))
        return "\n".join(lines) + "\n"

    # kinetween -> Blender

    def write_action(self, name: str, motion: "BVHMotion", first_frame: int, *, keep=None, location_joints=()):
        """A new action on the armature with ``motion``'s frames from scene frame ``first_frame``: a rotation
        key on every joint's bone (in its rotation mode) and a location key on ``location_joints``. ``keep``: a
        (Curves, frames) pair whose values are copied exactly at those frames (the key poses)."""
        order = [motion.names.index(n) for n in self.names]  # the file's joints in the model's order
        poses = []
        for k in range(motion.num_frames):
            rots, pos = motion.world(k)
            pose = []
            for j in range(len(self.names)):
                g = FROM_Y_UP @ rots[order[j]] @ TO_Y_UP
                rot = self.world_rot.inverted() @ g @ self.world_rot @ _unit(self.rest[j])
                m = rot.to_4x4()
                m.translation = self.world.inverted() @ (FROM_Y_UP @ pos[order[j]] / self.scale)
                pose.append(m)
            poses.append(pose)
        action, new_fcurve = new_action(self.obj, name)
        kept_curves, kept_frames = keep if keep else (None, set())
        for j, b in enumerate(self.bones):
            pb = self.obj.pose.bones[b]
            mode = pb.rotation_mode
            prop, size = {"QUATERNION": ("rotation_quaternion", 4), "AXIS_ANGLE": ("rotation_axis_angle", 4)}.get(
                mode, ("rotation_euler", 3))
            props = [(prop, size)] + ([("location", 3)] if j in location_joints else [])
            columns = {(p, i): [] for p, n in props for i in range(n)}
            prev_q = prev_e = None
            for k, pose in enumerate(poses):
                p = self.parents[j]
                basis = self.rest[j].inverted() @ pose[j] if p < 0 else \
                    (self.rest[p].inverted() @ self.rest[j]).inverted() @ pose[p].inverted() @ pose[j]
                loc, q, _ = basis.decompose()
                frame = first_frame + k
                if mode == "QUATERNION":
                    if prev_q is not None and prev_q.dot(q) < 0:
                        q.negate()
                    values = list(q)
                elif mode == "AXIS_ANGLE":
                    axis, angle = q.to_axis_angle()
                    values = [angle, *axis]
                else:
                    e = q.to_euler(mode, prev_e) if prev_e is not None else q.to_euler(mode)
                    values = list(e)
                if frame in kept_frames:  # the key pose itself, not its round trip through the file
                    values = [kept_curves.value(b, prop, i, frame, v) for i, v in enumerate(values)]
                    loc = Vector([kept_curves.value(b, "location", i, frame, v) for i, v in enumerate(loc)])
                if mode == "QUATERNION":
                    prev_q = Quaternion(values)
                elif mode != "AXIS_ANGLE":
                    prev_e = Euler(values, mode)
                for i, v in enumerate(values):
                    columns[(prop, i)].append(v)
                if j in location_joints:
                    for i in range(3):
                        columns[("location", i)].append(loc[i])
            for (p_name, i), column in columns.items():
                fc = new_fcurve(_path(b, p_name), i, b)
                fc.keyframe_points.add(len(column))
                co = [c for k, v in enumerate(column) for c in (first_frame + k, v)]
                fc.keyframe_points.foreach_set("co", co)
                for kp in fc.keyframe_points:
                    kp.interpolation = "LINEAR"
                fc.update()
        return action


# --- BVH text -> world rotations and positions --------------------------------------------------------------

class BVHMotion:
    """A parsed BVH (any channel layout): joint names, parents, offsets, channels and frame values."""

    def __init__(self, text: str):
        tokens = text.split()
        self.names, self.parents, self.offsets, self.channels = [], [], [], []
        stack, i, end_site = [], 0, False
        try:
            while tokens[i] != "MOTION":
                t = tokens[i]
                if t in ("ROOT", "JOINT"):
                    self.names.append(tokens[i + 1])
                    self.parents.append(stack[-1] if stack else -1)
                    i += 2
                elif t == "End":
                    end_site, i = True, i + 2
                elif t == "{":
                    if not end_site:
                        stack.append(len(self.names) - 1)
                    i += 1
                elif t == "}":
                    if end_site:
                        end_site = False
                    else:
                        stack.pop()
                    i += 1
                elif t == "OFFSET":
                    if not end_site:
                        self.offsets.append(Vector([float(v) for v in tokens[i + 1:i + 4]]))
                    i += 4
                elif t == "CHANNELS":
                    n = int(tokens[i + 1])
                    self.channels.append(tokens[i + 2:i + 2 + n])
                    i += 2 + n
                else:
                    i += 1
            self.num_frames = int(tokens[i + 2])
            self.frame_time = float(tokens[i + 5])
            values = [float(v) for v in tokens[i + 6:]]
        except (IndexError, ValueError) as e:
            raise AddonError(f"the server's BVH could not be read ({e})") from None
        width = sum(len(c) for c in self.channels)
        if len(values) != width * self.num_frames:
            raise AddonError(f"the server's BVH has {len(values)} values for {self.num_frames} frames of {width}")
        self.rows = [values[k * width:(k + 1) * width] for k in range(self.num_frames)]

    def world(self, k: int) -> tuple:
        """(world rotation matrix, world position) of each joint at frame ``k``."""
        row, c = self.rows[k], 0
        rots, pos = [], []
        for j, chans in enumerate(self.channels):
            t, r = self.offsets[j].copy(), Matrix.Identity(3)
            for name in chans:
                v = row[c]
                c += 1
                if name.endswith("position"):
                    t["XYZ".index(name[0])] = v
                else:
                    r = r @ Matrix.Rotation(math.radians(v), 3, _AXES[name[0]])
            p = self.parents[j]
            if p < 0:
                rots.append(r)
                pos.append(t)
            else:
                rots.append(rots[p] @ r)
                pos.append(pos[p] + rots[p] @ t)
        return rots, pos

"""An armature and its actions <-> BVH text on the armature's own bones, in pure Python (mathutils).

Every bone is a BVH joint, under its own name (``bvh.joint_names``: whitespace and braces become "_") and its own
parent, parents first; an armature with several root bones gets one more joint above them, ``kinetween_root`` at
the object's origin, which never moves and is never written back. The server finds how the rig maps onto the
model's body from those names and that hierarchy (as ``kinetween map`` does), or takes the Bone mapping.

Conventions (those of kinetween's files and of ``export_poses.py``): Y up, a Blender world point (x, y, z) is the
BVH point (x, z, -y); lengths are Blender units times ``scale``. A joint's OFFSET is its bone's rest head relative
to its parent's, in world axes; a leaf's End Site is its tail. A BVH joint's rotation is the rotation that takes the
rest pose to the pose, in world axes relative to its parent's, which is what Blender's BVH importer makes of it:
the world rotation of bone j is ``G_j = P_j R_j^-1`` (pose matrix times the inverse rest matrix, both in world
space). So the rest pose is the BVH's zero pose, whatever the bones' axes and rolls, and the way back,
``P_j = G_j R_j``, puts each bone's own roll back.

Poses are read from the action's F-curves and forward kinematics done here (``Matrix`` products on the bones'
rest matrices), not from the evaluated scene, so nothing in the scene changes (no frame changes, no mode
switches) and an action that is not assigned (an NLA strip's) reads the same. Constraints, drivers and bones that
do not inherit rotation or scale, or whose location is not local, are not evaluated.
"""

from mathutils import Euler, Matrix, Quaternion, Vector

from . import bvh
from .actions import AddonError, Curves, bone_path, new_action

TO_Y_UP = Matrix(((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)))  # Blender (x, y, z) -> (x, z, -y)
FROM_Y_UP = TO_Y_UP.transposed()
TOP = "kinetween_root"  # the joint above an armature's several root bones


def _unit(m) -> Matrix:
    """The rotation of a 3x3 or 4x4 matrix (columns normalised: an object's uniform scale removed)."""
    return m.to_3x3().normalized()


def _bones_parents_first(armature) -> list:
    out, stack = [], [b for b in reversed(armature.bones) if b.parent is None]
    while stack:
        b = stack.pop()
        out.append(b)
        stack.extend(reversed(b.children))
    return out


class Rig:
    """Armature object ``obj``, every bone a BVH joint (the module's conventions); ``scale``: file units per
    Blender unit."""

    def __init__(self, obj, scale: float):
        self.obj, self.scale = obj, float(scale)
        order = _bones_parents_first(obj.data)
        if not order:
            raise AddonError(f"{obj.name} has no bones")
        self.bones = [b.name for b in order]
        index = {n: j for j, n in enumerate(self.bones)}
        self.parents = [index[b.parent.name] if b.parent else -1 for b in order]
        self.rest = [b.matrix_local.copy() for b in order]  # armature space, rest pose
        self.tails = [b.tail_local - b.head_local for b in order]
        self.top = sum(p < 0 for p in self.parents) > 1  # several roots: a joint above them
        names = ([TOP] if self.top else []) + self.bones
        self.joints = bvh.joint_names(names)[1 if self.top else 0:]  # each bone's BVH name
        self.top_name = bvh.joint_names(names)[0] if self.top else None
        self.world = obj.matrix_world.copy()
        self.world_rot = _unit(self.world)
        heads = [m.translation for m in self.rest] + [m.translation + t for m, t in zip(self.rest, self.tails)]
        self.size = max(max(abs(h[i]) for h in heads) for i in range(3)) or 1.0  # armature units

    # Blender -> kinetween

    def pose_matrices(self, curves: Curves, frame: float) -> list:
        """Armature-space pose matrix of each bone at ``frame``, from ``curves`` (forward kinematics on the rest
        matrices and the F-curves' local transforms; bones without curves: their current values)."""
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
        """(world rotation G_j in Y-up axes, bone head in Y-up world and file units) of each bone."""
        rots, pos = [], []
        for j, m in enumerate(pose):
            g = self.world_rot @ _unit(m) @ (self.world_rot @ _unit(self.rest[j])).inverted()
            rots.append(TO_Y_UP @ g @ FROM_Y_UP)
            pos.append(TO_Y_UP @ (self.world @ m.translation) * self.scale)
        return rots, pos

    def _origin(self) -> Vector:
        return TO_Y_UP @ self.world.translation * self.scale

    def bvh_text(self, poses: list, fps: float) -> str:
        """A BVH of every bone (6 channels each, Y up) with one frame per armature-space pose list."""
        _, rest_pos = self._world(self.rest)
        k = 1 if self.top else 0
        names = ([self.top_name] if self.top else []) + self.joints
        parents = ([-1] if self.top else []) + [p + k if p >= 0 else (0 if self.top else -1) for p in self.parents]
        offsets = [self._origin()] if self.top else []
        ends = [None] if self.top else []
        leaves = set(range(len(self.bones))) - set(self.parents)
        for j, p in enumerate(self.parents):
            offsets.append(rest_pos[j] - rest_pos[p] if p >= 0 else
                           rest_pos[j] - self._origin() if self.top else rest_pos[j])
            ends.append(TO_Y_UP @ (self.world_rot @ self.tails[j]) * self.scale if j in leaves else None)
        rows = []
        for pose in poses:
            rots, pos = self._world(pose)
            values = bvh.channel_values(Matrix.Identity(3), self._origin()) if self.top else []
            for j, p in enumerate(self.parents):
                if p >= 0:
                    inv = rots[p].transposed()
                    values += bvh.channel_values(inv @ rots[j], inv @ (pos[j] - pos[p]))
                else:
                    values += bvh.channel_values(rots[j], pos[j] - self._origin() if self.top else pos[j])
            rows.append(values)
        return bvh.bvh_text(names, parents, offsets, ends, rows, fps)

    def mapping(self, table: dict) -> dict:
        """The Bone mapping ({body joint: [bone names]}) as the ``map`` the server takes: a mapping file's JSON
        object (``kinetween map --out``'s) on this rig's BVH joint names, each group in parent order."""
        index = {n: j for j, n in enumerate(self.bones)}
        depth = [0] * len(self.bones)
        for j, p in enumerate(self.parents):
            depth[j] = depth[p] + 1 if p >= 0 else 0
        body, used = {}, set()
        for joint, names in table.items():
            for n in names:
                if n not in index:
                    raise AddonError(f"Bone mapping: {joint}: {self.obj.name} has no bone {n!r}")
                if n in used:
                    raise AddonError(f"Bone mapping: bone {n!r} is in two rows (one body joint each)")
                used.add(n)
            body[joint] = [self.joints[index[n]] for n in sorted(names, key=lambda n: (depth[index[n]], index[n]))]
        joints = ([self.top_name] if self.top else []) + self.joints
        mapped = {n for g in body.values() for n in g}
        return {"format": "kinetween-rig-mapping", "version": 1, "rig_joints": joints, "body": body,
                "unmapped": [n for n in joints if n not in mapped], "notes": []}

    # kinetween -> Blender

    def _answer_poses(self, motion: "bvh.BVHMotion") -> list:
        """The answer's frames as armature-space pose matrices of the bones (by their BVH names)."""
        col = {n: i for i, n in enumerate(motion.names)}
        missing = [n for n in self.joints if n not in col]
        if missing:
            raise AddonError(f"the server's answer has no joint {missing[0]} ({len(missing)} of the armature's "
                             f"{len(self.joints)} bones missing)")
        order = [col[n] for n in self.joints]
        inv_world, inv_rot = self.world.inverted(), self.world_rot.inverted()
        poses = []
        for k in range(motion.num_frames):
            rots, pos = motion.world(k)
            pose = []
            for j, c in enumerate(order):
                g = FROM_Y_UP @ rots[c] @ TO_Y_UP
                m = (inv_rot @ g @ self.world_rot @ _unit(self.rest[j])).to_4x4()
                m.translation = inv_world @ (FROM_Y_UP @ pos[c] / self.scale)
                pose.append(m)
            poses.append(pose)
        return poses

    def write_action(self, name: str, motion: "bvh.BVHMotion", first_frame: int, *, keep=None, location_bones=()):
        """A new action on the armature with ``motion``'s frames from scene frame ``first_frame``: a rotation key
        on every bone (in its rotation mode), and a location key on ``location_bones`` and on every bone that the
        answer moves from its rest place. ``keep``: a (Curves, frames) pair whose values are copied exactly at
        those frames (the key poses)."""
        poses = self._answer_poses(motion)
        bases = []
        for j in range(len(self.bones)):
            p = self.parents[j]
            rel = self.rest[j].inverted() if p < 0 else (self.rest[p].inverted() @ self.rest[j]).inverted()
            bases.append([rel @ pose[j] if p < 0 else rel @ pose[p].inverted() @ pose[j] for pose in poses])
        tol = 1e-5 * self.size
        moved = {j for j, frames in enumerate(bases) if any(b.translation.length > tol for b in frames)}
        action, new_fcurve = new_action(self.obj, name)
        kept_curves, kept_frames = keep if keep else (None, set())
        for j, b in enumerate(self.bones):
            pb = self.obj.pose.bones[b]
            mode = pb.rotation_mode
            prop, size = {"QUATERNION": ("rotation_quaternion", 4), "AXIS_ANGLE": ("rotation_axis_angle", 4)}.get(
                mode, ("rotation_euler", 3))
            with_location = j in moved or b in location_bones
            props = [(prop, size)] + ([("location", 3)] if with_location else [])
            columns = {(p, i): [] for p, n in props for i in range(n)}
            prev_q = prev_e = None
            for k, basis in enumerate(bases[j]):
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
                    values = bvh.euler(q.to_matrix(), mode, prev_e)
                if frame in kept_frames:  # the key pose itself (as pose_matrices read it), not its round trip
                    values = [kept_curves.value(b, prop, i, frame, getattr(pb, prop)[i]) for i in range(size)]
                    loc = Vector([kept_curves.value(b, "location", i, frame, pb.location[i]) for i in range(3)])
                if mode == "QUATERNION":
                    prev_q = Quaternion(values)
                elif mode != "AXIS_ANGLE":
                    prev_e = values
                for i, v in enumerate(values):
                    columns[(prop, i)].append(v)
                if with_location:
                    for i in range(3):
                        columns[("location", i)].append(loc[i])
            for (p_name, i), column in columns.items():
                fc = new_fcurve(bone_path(b, p_name), i, b)
                fc.keyframe_points.add(len(column))
                co = [c for k, v in enumerate(column) for c in (first_frame + k, v)]
                fc.keyframe_points.foreach_set("co", co)
                for kp in fc.keyframe_points:
                    kp.interpolation = "LINEAR"
                fc.update()
        return action

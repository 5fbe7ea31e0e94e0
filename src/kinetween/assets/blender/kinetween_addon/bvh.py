"""BVH text in pure Python (mathutils): written from joints and frame values, and read back (any channel layout)
into world rotations and positions. The conventions of the values are the rig's (``rig.py``)."""

import math
import re

from mathutils import Matrix, Vector

from .actions import AddonError

CHANNELS = "Xposition Yposition Zposition Zrotation Xrotation Yrotation"
_WORDS = {"HIERARCHY", "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "MOTION", "Frames:"}  # ("root" is a name)
_AXES = {"X": Vector((1, 0, 0)), "Y": Vector((0, 1, 0)), "Z": Vector((0, 0, 1))}


def joint_names(names) -> list:
    """Blender names -> BVH joint names: one token each (whitespace and braces become "_", a BVH keyword gets one
    after it), all different."""
    out, seen = [], set()
    for name in names:
        base = re.sub(r"[\s{}]+", "_", name) or "_"
        if base in _WORDS:
            base += "_"
        token, k = base, 1
        while token in seen:
            k += 1
            token = f"{base}_{k}"
        seen.add(token)
        out.append(token)
    return out


def bvh_text(names, parents, offsets, ends, rows, fps: float) -> str:
    """A BVH with joints ``names`` (parents first; ``parents[j]`` -1 for the one root), their ``offsets`` and End
    Site offsets (``ends[j]``: None where the joint has children), 6 channels each (``CHANNELS``) and one line
    per row of values."""
    children = [[] for _ in names]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    lines = ["HIERARCHY"]
    stack = [(0, 0, False)]
    while stack:  # depth first, without recursion (a long chain of bones: a tail, hair)
        j, depth, closing = stack.pop()
        pad = "\t" * depth
        if closing:
            lines.append(f"{pad}}}")
            continue
        off = offsets[j]
        lines += [f"{pad}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}", f"{pad}{{",
                  f"{pad}\tOFFSET {off.x:.9f} {off.y:.9f} {off.z:.9f}", f"{pad}\tCHANNELS 6 {CHANNELS}"]
        if not children[j]:
            e = ends[j]
            lines += [f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {e.x:.9f} {e.y:.9f} {e.z:.9f}",
                      f"{pad}\t}}"]
        stack.append((j, depth, True))
        stack.extend((c, depth + 1, False) for c in reversed(children[j]))
    lines += ["MOTION", f"Frames: {len(rows)}", f"Frame Time: {1.0 / fps:.9f}"]
    lines += [" ".join(f"{v:.9f}" for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def _turn(axis: int, t: float) -> list:
    """The 3x3 rotation by ``t`` about axis 0, 1 or 2 (right-handed), as lists."""
    m = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    p, q = (axis + 1) % 3, (axis + 2) % 3
    m[p][p] = m[q][q] = math.cos(t)
    m[q][p], m[p][q] = math.sin(t), -math.sin(t)
    return m


def _mul(a, b) -> list:
    return [[sum(a[r][n] * b[n][c] for n in range(3)) for c in range(3)] for r in range(3)]


def euler(m, order: str, prev=None) -> list:
    """Euler angles (radians, one per axis in ``order``'s letters, as Blender's ``rotation_euler`` holds them) of
    the 3x3 rotation ``m``; Blender's order "XYZ" is R = Rz Ry Rx. The first two angles as usual, the last one
    from what is left of ``m`` once they are taken out: near gimbal lock the first and last angles are each
    ill-conditioned but this way their errors cancel (mathutils' ``to_euler`` puts a bone a millimetre off there).
    ``prev``: the angles of the frame before; of the two solutions, the one nearest to it, each angle within pi
    of it (continuous curves)."""
    i, j, k = ("XYZ".index(c) for c in order)
    sign = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    r = [[float(m[row][col]) for col in range(3)] for row in range(3)]
    cb = math.hypot(r[k][j], r[k][k])
    b = math.atan2(-sign * r[k][i], cb)
    a = math.atan2(sign * r[k][j], r[k][k]) if cb > 1e-9 else 0.0
    rest = _mul(r, _mul(_turn(i, -a), _turn(j, -b)))  # = Rk(c)
    p, q = (k + 1) % 3, (k + 2) % 3
    c = math.atan2(rest[q][p] - rest[p][q], rest[p][p] + rest[q][q])
    solutions = [(a, b, c), (a + math.pi, math.pi - b, c + math.pi)]
    if prev is None:
        best = solutions[0]
    else:
        def near(angles):
            return [v + 2 * math.pi * round((p - v) / (2 * math.pi)) for v, p in zip(angles, prev_abc)]

        prev_abc = (prev[i], prev[j], prev[k])
        best = min((near(sol) for sol in solutions), key=lambda s: sum(abs(v - p) for v, p in zip(s, prev_abc)))
    out = [0.0, 0.0, 0.0]
    out[i], out[j], out[k] = best
    return out


def channel_values(local: Matrix, t: Vector) -> list:
    """A joint's 6 channel values for local rotation ``local`` (3x3) and translation ``t``."""
    x, y, z = euler(local, "YXZ")  # R = Rz Rx Ry: the channels' order Zrotation Xrotation Yrotation
    return [t.x, t.y, t.z, math.degrees(z), math.degrees(x), math.degrees(y)]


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

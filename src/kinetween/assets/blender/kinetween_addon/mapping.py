"""The Bone mapping: one row per joint of the model's body with the armature's bones folded onto it, an override of
the mapping the server detects from the bones' names and hierarchy. **Fill bone mapping** starts it from what
``kinetween map`` detects (the command run on this machine, on the armature's rest pose as BVH)."""

import json
import os
import subprocess
import tempfile

from . import client
from .actions import AddonError


def row_bones(text: str, bones) -> list:
    """A row's bones: one bone name, or several separated by commas (a spine of three bones on one joint)."""
    text = text.strip()
    if not text:
        return []
    if text in bones:
        return [text]
    return [n.strip() for n in text.split(",") if n.strip()]


def table_of(armature) -> dict:
    """{body joint: [bone names]} of the rows that name bones; {} when none do (the server detects the mapping)."""
    bones = armature.bones
    out = {}
    for entry in armature.kinetween_bones:
        names = row_bones(entry.bone, bones)
        if names:
            out[entry.joint] = names
    return out


def body_joints(info) -> list:
    """The model's body joints that a rig maps onto: its skeleton's names from the trajectory joint on (the static
    root above the hips is never mapped)."""
    sk = info["model"]["skeleton"]
    return list(sk["names"])[int(sk.get("trajectory_joint", 0)):]


def detect(command: str, bvh_text: str, timeout: float = 120.0) -> dict:
    """``kinetween map REST.bvh --out MAP.json`` on the rig's BVH: the mapping file's JSON object. AddonError with
    the command's one-line message when it fails (e.g. a body part it does not find, and the candidates)."""
    exe = client.find_command(command)
    if exe is None:
        raise AddonError(f"Fill bone mapping runs `kinetween map` on this machine, and the command {command!r} was "
                         "not found (set its path in the add-on's preferences, or fill the rows by hand)")
    with tempfile.TemporaryDirectory(prefix="kinetween-map-") as tmp:
        clip, out = os.path.join(tmp, "rig.bvh"), os.path.join(tmp, "map.json")
        with open(clip, "w", encoding="utf-8") as f:
            f.write(bvh_text)
        try:
            proc = subprocess.run([exe, "map", clip, "--out", out], stdin=subprocess.DEVNULL, capture_output=True,
                                  text=True, timeout=timeout, check=False)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise AddonError(f"{exe} map: {' '.join(str(e).split())}") from None
        if proc.returncode != 0 or not os.path.exists(out):
            lines = [line for line in (proc.stderr + proc.stdout).splitlines() if line.strip()]
            message = lines[-1] if lines else f"exit code {proc.returncode}"
            raise AddonError(f"kinetween map: {message.replace('kinetween: error: ', '')}")
        with open(out, encoding="utf-8") as f:
            return json.load(f)


def fill(armature, joints: list, detected, bone_of: dict) -> tuple:
    """Rewrite the rows: one per body joint of ``joints``, from ``detected`` (a mapping's JSON object on the BVH
    names, ``bone_of`` turning them back into bone names) or, where it has none, the row's old bones if they still
    exist. (mapped, [body joints left empty])."""
    old = {e.joint: e.bone for e in armature.kinetween_bones}
    groups = (detected or {}).get("body", {})
    table = armature.kinetween_bones
    table.clear()
    empty = []
    for joint in joints:
        names = [bone_of[n] for n in groups.get(joint, []) if n in bone_of]
        if not names:
            names = [n for n in row_bones(old.get(joint, ""), armature.bones) if n in armature.bones]
        entry = table.add()
        entry.joint, entry.bone = joint, ", ".join(names)
        if not names:
            empty.append(joint)
    return len(joints) - len(empty), empty

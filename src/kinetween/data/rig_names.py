"""Joint names of other rigs: the alias table, left/right from a name, and the search that finds the training
body's parts on a rig (``find_body_parts``; ``retarget.detect_mapping`` wraps it).

Covered naming schemes (examples): the training skeleton (``Hips Spine Chest Shoulder_L UpperArm_L LowerArm_L
Hand_L UpperLeg_L LowerLeg_L Foot_L Toes_L``), CMU (``Hips LHipJoint LeftUpLeg LeftLeg LeftFoot LeftToeBase
lowerback Spine1 LeftShoulder LeftArm``, and the older ``LeftHip LeftKnee LeftAnkle lowerneck LeftCollar
LeftShoulder LeftElbow LeftWrist``), DAZ / Poser (``hip abdomen chest rCollar rShldr rForeArm rHand rButtock rThigh
rShin rFoot``), Blender / Rigify (``pelvis spine spine.001 shoulder.L upper_arm.L forearm.L hand.L thigh.L shin.L
foot.L toe.L``, ``DEF-`` prefixes), Mixamo with any ``prefix:`` (``mixamorig:LeftUpLeg``), the Unreal mannequin
(``pelvis spine_01 clavicle_l upperarm_l upperarm_twist_01_l lowerarm_l hand_l thigh_l calf_l foot_l ball_l``),
SMPL / AMASS (``pelvis left_hip left_knee left_ankle left_foot spine1 left_collar left_shoulder left_elbow
left_wrist``), LaFAN1 (``Hips LeftUpLeg LeftLeg LeftFoot LeftToe Spine Spine1 Spine2 LeftShoulder LeftArm``), VRM
(``J_Bip_L_UpperArm``) and 3ds Max Biped (``Bip01 L Thigh``).

The search is structural, anchored on the least ambiguous names: a knee (``knee shin calf leg lowerleg``) and a
forearm (``forearm lowerarm elbow``) on each side and a head; the hips are where the two legs meet, the spine is the
path from the hips to the head, and the thigh, foot, toes, upper arm, collar and hand are found from those anchors
(so "shoulder", a collar in Mixamo and an upper arm in CMU, is decided by its place in the chain).
"""

from __future__ import annotations

import re
from functools import lru_cache

import numpy as np

from kinetween.data.body import BODY_JOINTS
from kinetween.data.skeleton import Skeleton
from kinetween.errors import RetargetError

# Base names (lower case, no separators, no side, trailing digits dropped) for each role.
ROLES = {
    "hips": {"hips", "hip", "pelvis", "hipsroot", "cog", "torsobase"},
    "neck": {"neck", "lowerneck", "upperneck", "neckbase"},
    "head": {"head"},
    "headalt": {"face", "skull", "headtop"},
    "collar": {"collar", "clavicle", "shoulder", "scapula", "shoulderblade", "clav"},
    "upperarm": {"upperarm", "arm", "shldr", "shoulder", "humerus", "uparm", "bicep", "armupper", "uarm"},
    "forearm": {"forearm", "lowerarm", "elbow", "loarm", "lowarm", "armlower", "farm", "forarm"},
    "hand": {"hand", "wrist", "palm"},
    "thigh": {"thigh", "upleg", "upperleg", "hip", "femur", "legupper", "uleg", "upperthigh"},
    "knee": {"knee", "shin", "calf", "lowerleg", "leg", "crus", "loleg", "lowleg", "leglower", "lleg"},
    "foot": {"foot", "ankle"},
    "toe": {"toe", "toes", "toebase", "ball", "foottoe", "toe0"},
    "hipbone": {"buttock", "hipjoint", "pelvis", "hip"},
    "finger": {"thumb", "index", "middle", "mid", "ring", "pinky", "little", "finger", "fingers", "handthumb",
               "handindex", "handmiddle", "handring", "handpinky", "indexfinger", "middlefinger", "ringfinger",
               "pinkyfinger", "carpal"},
    "face": {"eye", "eyes", "jaw", "tongue", "teeth", "eyelid", "brow", "lip", "nose", "ear", "headend",
             "headtopend"},
}
_PREFIXES = re.compile(r"^(def|org|mch|cc_base_|j_bip_[clr]_|j_bip_|bip0?1\s*|bip\d*_)", re.IGNORECASE)
_SIDE_WORD = re.compile(r"(left|right)", re.IGNORECASE)
_SIDE_SUFFIX = re.compile(r"[._\-\s]([lr])(?:[._\-\s]?\d+)?$", re.IGNORECASE)
_SIDE_PREFIX = re.compile(r"^([lr])[._\-\s]", re.IGNORECASE)


def _base(text: str) -> str:
    return re.sub(r"[^a-z0-9]", "", text.lower())


def _strip_digits(base: str) -> str:
    return re.sub(r"\d+$", "", base) or base


def _known(base: str) -> bool:
    b = _strip_digits(base)
    return any(b in names for names in ROLES.values())


@lru_cache(maxsize=4096)  # pure, and asked twice per joint by find_body_parts: a rig's first mapping is 0.3 ms less
def parse_name(name: str) -> tuple[str | None, str]:
    """A joint name -> (side "L", "R" or None, base name: lower case, no namespace, prefix, side or separators).

    ``mixamorig:LeftUpLeg`` -> ("L", "upleg"); ``thigh.L`` -> ("L", "thigh"); ``upperarm_twist_01_l`` -> ("L",
    "upperarmtwist01"); ``rShldr`` -> ("R", "shldr"); ``LHipJoint`` -> ("L", "hipjoint"); ``spine.001`` -> (None,
    "spine001")."""
    text = re.split(r"[:|]", name)[-1].strip()
    m = _PREFIXES.match(text)
    side = None
    if m and m.group(0).lower().startswith("j_bip_") and len(m.group(0)) == 8:
        side = m.group(0)[6].upper() if m.group(0)[6].lower() in "lr" else None
    text = text[m.end():] if m and m.end() < len(text) else text
    text = text.lstrip("-_. ")
    word = _SIDE_WORD.search(text)
    if word:
        side = side or word.group(1)[0].upper()
        text = text[:word.start()] + text[word.end():]
    elif _SIDE_SUFFIX.search(text):
        s = _SIDE_SUFFIX.search(text)
        side, text = s.group(1).upper(), text[:s.start()] + text[s.end():].lstrip("0123456789")
    elif _SIDE_PREFIX.match(text):
        side, text = text[0].upper(), text[2:]
    elif len(text) > 2 and text[0] in "lrLR" and _known(_base(text[1:])):
        side, text = text[0].upper(), text[1:]  # lShldr, rThigh, LHipJoint, lhand
    return side, _base(text)


def roles_of(name: str) -> set[str]:
    """The roles a joint name can play (``ROLES`` keys, plus "twist" for twist and roll bones)."""
    side, base = parse_name(name)
    b = _strip_digits(base)
    out = {role for role, names in ROLES.items() if b in names}
    if "twist" in base or "roll" in base:
        out = {"twist"}
    if side and "hip" in out:
        out.discard("hips")
    if not side:
        out -= {"hipbone"} if b != "hipjoint" else set()
    if b.startswith("neck") or b.endswith("neck"):
        out.add("neck")
    if b.startswith("spine") or b in {"abdomen", "chest", "upperchest", "lowerback", "upperback", "torso",
                                      "waist", "belly", "abdomen2", "chest2"}:
        out.add("spine")
    return out


def _depths(sk: Skeleton) -> np.ndarray:
    d = np.zeros(sk.num_joints, dtype=int)
    for j, p in enumerate(sk.parents):
        d[j] = d[p] + 1 if p >= 0 else 0
    return d


def _ancestors(sk: Skeleton, j: int) -> list[int]:
    """j's ancestors, nearest first."""
    out = []
    while sk.parents[j] >= 0:
        j = sk.parents[j]
        out.append(j)
    return out


def _path(sk: Skeleton, top: int, j: int) -> list[int]:
    """Joints from just below ``top`` down to ``j`` (inclusive), in parent order; [] if top is not above j."""
    chain = [j]
    while chain[-1] != top:
        p = sk.parents[chain[-1]]
        if p < 0:
            return []
        chain.append(p)
    return chain[::-1][1:]


def _descendants_bfs(sk: Skeleton, j: int) -> list[int]:
    out, queue = [], [j]
    while queue:
        k = queue.pop(0)
        kids = sk.children(k)
        out += kids
        queue += kids
    return out


def rest_positions(sk: Skeleton) -> np.ndarray:
    """(J, 3) joint positions with every rotation zero."""
    pos = np.zeros((sk.num_joints, 3))
    for j, p in enumerate(sk.parents):
        pos[j] = sk.offsets[j] + (pos[p] if p >= 0 else 0)
    return pos


def _candidates(sk: Skeleton, role: str, limit: int = 6) -> str:
    names = [n for n in sk.names if role in roles_of(n)] or list(sk.names)
    return ", ".join(names[:limit]) + (", ..." if len(names) > limit else "")


def _pick(sk: Skeleton, joints, depth) -> int | None:
    return min(joints, key=lambda j: (depth[j], j)) if joints else None


def _forward_of_feet(sk: Skeleton, knees, rest: np.ndarray) -> np.ndarray:
    """The rest pose's forward direction, from each knee's first child (the foot) to the farthest point below it
    (toes or the foot's End Site), averaged over the knees; zeros if the feet give none."""
    fwd = np.zeros(3)
    for k in knees:
        kids = sk.children(k)
        if not kids:
            continue
        foot = kids[0]
        tips = [rest[j] for j in [foot] + _descendants_bfs(sk, foot)]
        tips += [rest[j] + sk.end_sites[j] for j in [foot] + _descendants_bfs(sk, foot) if j in sk.end_sites]
        far = max(tips, key=lambda t: np.linalg.norm(t - rest[foot]))
        fwd += far - rest[foot]
    return fwd


def _lateral(sk: Skeleton, knees, rest: np.ndarray, root: int) -> np.ndarray | None:
    """The rest pose's left direction (up x forward, Y-up X-left Z-forward is right-handed), or None."""
    up = rest[root] - rest[list(knees)].mean(axis=0)
    fwd = _forward_of_feet(sk, knees, rest)
    fwd = fwd - up * (fwd @ up) / max(up @ up, 1e-12)
    if np.linalg.norm(up) < 1e-9 or np.linalg.norm(fwd) < 1e-9:
        return None
    return np.cross(up, fwd)


def find_body_parts(sk: Skeleton) -> tuple[dict[str, tuple[str, ...]], list[str]]:
    """A rig's skeleton -> ({body joint: rig joints in parent order, the chain folded onto it}, notes on anything
    doubtful). Body joints the rig lacks are left out. Raises RetargetError naming the missing part."""
    roles = [roles_of(n) for n in sk.names]
    sides = [parse_name(n)[0] for n in sk.names]
    depth = _depths(sk)
    rest = rest_positions(sk)
    notes: list[str] = []

    def by_role(role, side):
        return [j for j in range(sk.num_joints) if role in roles[j] and sides[j] == side]

    anchors: dict = {}
    left = None
    for role, part in (("knee", "leg"), ("forearm", "arm")):
        for side in "LR":
            anchors[role, side] = _pick(sk, by_role(role, side), depth)
        if anchors[role, "L"] is None and anchors[role, "R"] is None:
            unsided = sorted(by_role(role, None), key=lambda j: (depth[j], j))[:2]
            if role == "knee" and len(unsided) == 2:
                left = _lateral(sk, unsided, rest, 0)
            if len(unsided) == 2 and left is not None:
                a, b = unsided if (rest[unsided[0]] - rest[unsided[1]]) @ left > 0 else unsided[::-1]
                anchors[role, "L"], anchors[role, "R"] = a, b
                notes.append(f"{part}s: left/right not in the names; decided from the rest pose "
                             f"({sk.names[a]} left, {sk.names[b]} right)")
        for side in "LR":
            if anchors[role, side] is None:
                what = "knee/shin" if role == "knee" else "forearm/elbow"
                raise RetargetError(f"{'left' if side == 'L' else 'right'} {part}: no {what} joint found "
                                    f"(candidates: {_candidates(sk, role)})")
        if role == "knee" and left is None:
            left = _lateral(sk, (anchors["knee", "L"], anchors["knee", "R"]), rest, 0)
            if left is not None and (rest[anchors["knee", "L"]] - rest[anchors["knee", "R"]]) @ left < 0:
                notes.append(f"doubtful: the left leg ({sk.names[anchors['knee', 'L']]}) is on the right of the "
                             "rest pose (as seen from the feet); the names are trusted")
    groups: dict[str, tuple[str, ...]] = {}
    name = sk.names
    # Legs: the hips are where they meet.
    kl, kr = anchors["knee", "L"], anchors["knee", "R"]
    above_l = [kl] + _ancestors(sk, kl)
    hips = next((a for a in _ancestors(sk, kr) if a in above_l), None)
    if hips is None:
        raise RetargetError(f"hips: the legs ({name[kl]}, {name[kr]}) have no common parent")
    groups["Hips"] = (name[hips],)
    for side in "LR":
        knee = anchors["knee", side]
        thigh_path = _path(sk, hips, sk.parents[knee]) if sk.parents[knee] != hips else []
        if not thigh_path:
            raise RetargetError(f"{'left' if side == 'L' else 'right'} leg: no thigh joint between the hips "
                                f"({name[hips]}) and {name[knee]}")
        groups[f"UpperLeg_{side}"] = tuple(name[j] for j in thigh_path)
        below = _descendants_bfs(sk, knee)
        foot = next((j for j in below if "foot" in roles[j]), None)
        if foot is None and len(sk.children(knee)) == 1:
            foot = sk.children(knee)[0]
        if foot is None:
            raise RetargetError(f"{'left' if side == 'L' else 'right'} leg: no foot/ankle joint below {name[knee]} "
                                f"(candidates: {_candidates(sk, 'foot')})")
        groups[f"LowerLeg_{side}"] = tuple(name[j] for j in [knee] + _path(sk, knee, foot)[:-1])
        groups[f"Foot_{side}"] = (name[foot],)
        toes = next((j for j in _descendants_bfs(sk, foot) if "toe" in roles[j]), None)
        kids = sk.children(foot)
        if toes is None and len(kids) == 1 and not roles[kids[0]] & {"twist"}:
            toes = kids[0]
        if toes is not None:
            groups[f"Foot_{side}"] = tuple(name[j] for j in [foot] + _path(sk, foot, toes)[:-1])
            groups[f"Toes_{side}"] = (name[toes],)
    # Head and spine.
    in_limbs = {j for g in groups.values() for n in g for j in [name.index(n)]} - {hips}
    below_hips = set(_descendants_bfs(sk, hips))
    heads = [j for j in below_hips if "head" in roles[j] and sides[j] is None] or \
            [j for j in below_hips if "headalt" in roles[j] and sides[j] is None]
    head = _pick(sk, heads, depth)
    if head is None:
        raise RetargetError(f"head: no head joint found (candidates: {_candidates(sk, 'neck')})")
    spine = _path(sk, hips, head)
    if not spine or in_limbs & set(spine):
        raise RetargetError(f"head: {name[head]} is not above the hips ({name[hips]}) on a spine")
    groups["Head"] = (name[head],)
    necks = [j for j in spine[:-1] if "neck" in roles[j] and np.linalg.norm(sk.offsets[j]) > 1e-9]
    neck_start = necks[0] if necks else (spine[-2] if len(spine) >= 2 else None)
    if neck_start is not None:
        i = spine.index(neck_start)
        groups["Neck"] = tuple(name[j] for j in spine[i:-1])
        if not necks:
            notes.append(f"neck: no joint named neck; {name[neck_start]} (the head's parent) taken")
        torso = spine[:i]
    else:
        torso = []
    if torso:
        top = rest[neck_start]
        length = np.linalg.norm(top - rest[hips]) or 1.0
        frac = np.array([np.linalg.norm(rest[j] - rest[hips]) / length for j in torso])
        groups["Spine"] = (name[torso[0]],)
        if len(torso) >= 2:
            c = 1 + int(np.argmin(np.abs(frac[1:] - 0.6)))  # the training body's chest is 60% of hips -> neck
            groups["Spine"] = tuple(name[j] for j in torso[:c])
            groups["Chest"] = tuple(name[j] for j in torso[c:])
        else:
            notes.append(f"spine: one joint ({name[torso[0]]}); the chest keeps its reference pose")
    else:
        notes.append("spine: no joint between the hips and the neck; spine and chest keep their reference pose")
    # Arms, from the forearm up to the spine and down to the hand.
    for side in "LR":
        fore = anchors["forearm", side]
        ups = [a for a in _ancestors(sk, fore) if a in spine or a == hips]
        branch = ups[0] if ups else None
        if branch is None:
            raise RetargetError(f"{'left' if side == 'L' else 'right'} arm: {name[fore]} does not hang from the spine "
                                f"({', '.join(name[j] for j in spine)})")
        path = _path(sk, branch, sk.parents[fore])
        if not path:
            raise RetargetError(f"{'left' if side == 'L' else 'right'} arm: no upper arm joint above {name[fore]}")
        upper = next((k for k in range(len(path) - 1, -1, -1) if "upperarm" in roles[path[k]]), len(path) - 1)
        if upper == 0 and len(path) > 1 and "collar" in roles[path[0]] and "upperarm" not in roles[path[1]]:
            upper = len(path) - 1
        groups[f"UpperArm_{side}"] = tuple(name[j] for j in path[upper:])
        if upper > 0:
            groups[f"Shoulder_{side}"] = tuple(name[j] for j in path[:upper])
        below = _descendants_bfs(sk, fore)
        hand = next((j for j in below if "hand" in roles[j]), None)
        kids = [k for k in sk.children(fore) if "twist" not in roles[k]]
        if hand is None and len(kids) == 1:
            hand = kids[0]
        groups[f"LowerArm_{side}"] = tuple(name[j] for j in [fore] + (_path(sk, fore, hand)[:-1] if hand else []))
        if hand is not None:
            groups[f"Hand_{side}"] = (name[hand],)
    _fold_twists(sk, groups, roles)
    return {b: groups[b] for b in BODY_JOINTS if b in groups}, notes


def _fold_twists(sk: Skeleton, groups: dict, roles) -> None:
    """Twist and roll bones hanging off a mapped joint (Unreal's ``upperarm_twist_01_l``) fold onto its body
    joint, after the chain."""
    owner = {n: b for b, g in groups.items() for n in g}
    for j, n in enumerate(sk.names):
        if n in owner or "twist" not in roles[j]:
            continue
        p = sk.parents[j]
        while p >= 0 and sk.names[p] not in owner and "twist" in roles[p]:
            p = sk.parents[p]
        if p >= 0 and sk.names[p] in owner:
            b = owner[sk.names[p]]
            groups[b] = groups[b] + (n,)
            owner[n] = b

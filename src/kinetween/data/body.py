"""The model's body: the training skeleton's joints and what was measured about it (its standing and mean poses,
the hinges of its limbs, its planted feet, the height of its ankles). Retargeting maps every rig onto this body
(``rig_names`` finds its parts on a rig; ``retarget_plan``, ``limb_calibration`` and ``mean_pose_fit`` use the rest).
"""

from __future__ import annotations

# The training skeleton's joints (the model's body), in its order, with the part each is and what it aims at.
BODY_JOINTS = ("joint_Root", "Hips", "Spine", "Chest", "Neck", "Head", "Shoulder_L", "UpperArm_L", "LowerArm_L",
               "Hand_L", "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R", "UpperLeg_L", "LowerLeg_L", "Foot_L",
               "Toes_L", "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R")
# body joint -> (the body joints its bone points at, first mapped one wins; the rest-frame axis that fixes the
# twist about the bone). No aim: the joint keeps its parent's alignment (head, hands, toes).
BODY_AIMS = {"Hips": (("Spine", "Chest", "Neck"), "left"), "Spine": (("Chest", "Neck", "Head"), "left"),
             "Chest": (("Neck", "Head"), "left"), "Neck": (("Head",), "left")}
for _s in "LR":
    BODY_AIMS.update({f"Shoulder_{_s}": ((f"UpperArm_{_s}",), "fwd"), f"UpperArm_{_s}": ((f"LowerArm_{_s}",), "fwd"),
                      f"LowerArm_{_s}": ((f"Hand_{_s}",), "fwd"), f"UpperLeg_{_s}": ((f"LowerLeg_{_s}",), "fwd"),
                      f"LowerLeg_{_s}": ((f"Foot_{_s}",), "fwd"), f"Foot_{_s}": ((f"Toes_{_s}",), "left")})
# A standing pose of the training skeleton (local XYZW quaternions, frame 0 of the bundled fixture
# dataset-1_bow_sad_001.bvh, rounded): the body's reference pose. A real pose rather than the skeleton's all-zero
# rest, in which every bone lies along X and the twist of a limb means nothing.
BODY_STANDING_POSE = (
    (0.0, 0.0, 0.0, 1.0), (-0.0181, -0.0387, 0.7102, 0.7027), (0.7113, -0.0158, 0.0117, 0.7026),
    (0.0124, -0.0057, -0.0289, 0.9995), (0.0076, -0.0079, -0.0172, 0.9998), (-0.0118, -0.0319, 0.1013, 0.9943),
    (-0.5043, -0.5117, -0.498, 0.4857), (0.0122, 0.037, -0.6047, 0.7955), (0.1515, -0.1626, 0.0253, 0.9747),
    (0.0441, 0.0218, 0.0725, 0.9962), (0.53, -0.5066, 0.4619, 0.4991), (0.0073, 0.1027, -0.5769, 0.8103),
    (0.1544, -0.1658, 0.0263, 0.9736), (0.0491, -0.0214, 0.0844, 0.995), (0.1258, -0.0552, 0.9898, 0.0379),
    (-0.0006, 0.1625, 0.0002, 0.9867), (0.0443, -0.472, 0.0309, 0.8799), (0.0003, -0.1441, -0.0005, 0.9896),
    (0.9893, 0.0293, -0.0787, 0.119), (0.0014, 0.1693, -0.0001, 0.9856), (-0.1478, -0.5195, 0.0995, 0.8357),
    (-0.0004, -0.1476, 0.0005, 0.9891))

# The training data's mean pose (local XYZW quaternions): per joint, the chordal mean (the nearest rotation to the
# sum of rotation matrices) over every frame of the training split of `kinetween prepare
# ../shared/data/bandai_namco ../shared/data/bandai_namco_part2_more.zip` (161 minutes; runs-only script
# recorded in docs/retargeting.md). Retargeting fits what a rig's bones leave free to it (``mean_pose_fit``).
# joint_Root and Hips are the standing pose's: the hips' rotation is the character's heading, never fitted.
BODY_MEAN_POSE = (
    (0.0, 0.0, 0.0, 1.0), (-0.0181, -0.0387, 0.7102, 0.7027), (0.7041, -0.032, 0.0384, 0.7083),
    (-0.006, 0.0092, 0.032, 0.9994), (-0.0115, 0.0029, 0.0394, 0.9992), (-0.0091, 0.0006, 0.0013, 1.0),
    (-0.4124, -0.4231, -0.5768, 0.564), (-0.0448, -0.2002, -0.4836, 0.8509), (0.159, -0.3704, 0.0725, 0.9123),
    (0.0347, 0.0345, 0.1546, 0.9868), (0.4492, -0.4207, 0.5401, 0.574), (-0.0304, -0.2105, -0.4645, 0.8596),
    (0.0154, -0.3636, 0.0147, 0.9313), (0.0547, -0.0203, 0.1895, 0.9801), (-0.0623, 0.0631, -0.9952, 0.0409),
    (0.0003, 0.2736, -0.0001, 0.9618), (0.0384, -0.5419, -0.024, 0.8392), (-0.0004, -0.1432, -0.0, 0.9897),
    (0.9924, -0.0089, -0.0497, 0.112), (0.0002, 0.2583, -0.0, 0.9661), (0.0508, -0.5381, -0.0076, 0.8413),
    (-0.0006, -0.1454, -0.0, 0.9894))

# The hinges of the training body: upper joint -> (its child, the child's child, the bend's normal in the upper
# joint's frame, the same normal in the child's frame). The normal, (child - upper) x (grandchild - child), over
# the frames where the limb bends by more than 20 degrees (about 3,000 frames per limb of 31 bandai_namco clips,
# every 25th file): mean cos to the mean 1.000 in the thigh, shin and upper arm frames, 0.955 / 0.968 in the left /
# right forearm's (the forearm twists). Retargeting turns each rig's limbs about their bones so that their bends
# have these normals too (``limb_calibration.calibrate_limbs``).
BODY_HINGES = {f"Upper{limb}_{s}": (f"Lower{limb}_{s}", f"{end}_{s}", upper, lower)
               for s, arm_lower in (("L", (0.0, -0.92, 0.393)), ("R", (0.0, -0.996, 0.085)))
               for limb, end, upper, lower in (("Arm", "Hand", (0.0, -1.0, 0.0), arm_lower),
                                               ("Leg", "Foot", (0.0, 1.0, 0.0), (0.0, 1.0, 0.0)))}

# The training body's planted feet: world up in each Foot joint's frame while the ankle is on the floor and still
# (within 2 cm of its 10th-percentile height, under 10 cm/s), the mean over 13 bandai_namco clips (every 60th file):
# each clip's own mean within 3.9 (left) / 5.8 (right) degrees of this. Retargeting rolls a rig's feet about their
# bones so that they are planted as these are (``limb_calibration.calibrate_limbs``) when they differ by more than that.
BODY_PLANTED_UP = {"Foot_L": (-0.619, 0.013, 0.786), "Foot_R": (0.619, -0.006, -0.785)}
PLANTED_SPREAD_DEG = 6.0

# The training body's ankles over its floor (cm): the lower of Foot_L / Foot_R on the 5th percentile of the frames
# of each of the five sample clips (11.736-11.739).
BODY_ANKLE_HEIGHT = 11.74

"""The planted-contact term ``l_foot`` (training/losses.py) on a real walk."""

from pathlib import Path

import torch

from kinetween.data.bvh import load_bvh
from kinetween.data.kinematics import global_positions
from kinetween.training.losses import LOSS_TERMS, contact_mask, motion_losses

WALK = Path(__file__).parent / "fixtures" / "real" / "dataset-1_walk_happy_002.bvh"


def _walk():
    m = load_bvh(WALK).resample(15.0)
    hips = m.skeleton.index("Hips")
    pos = torch.from_numpy(global_positions(m)[:, hips:]).float()[None] * 0.01  # Hips' subtree, metres
    return m.skeleton.names[hips:], pos, torch.ones(pos.shape[:2], dtype=torch.bool)


def test_contacts_of_a_real_walk_are_its_toes_part_of_the_time():
    names, pos, valid = _walk()
    c = contact_mask(pos, valid)[0]  # (T - 1, J)
    planted = {names[j] for j in range(len(names)) if c[:, j].any()}
    assert planted <= {"Toes_L", "Toes_R", "Foot_L", "Foot_R"} and {"Toes_L", "Toes_R"} <= planted
    share = c[:, names.index("Toes_L")].float().mean()
    assert 0.1 < share < 0.7  # a walking foot is planted for part of each step
    valid[:, 20:] = False  # padding is never planted
    assert not contact_mask(pos, valid)[0, 19:].any()


def test_l_foot_is_small_on_real_motion_and_grows_with_a_slide():
    names, pos, valid = _walk()
    B, T, J, _ = pos.shape
    key = torch.zeros(B, T, dtype=torch.bool)
    key[:, 0] = True
    feats = torch.zeros(B, T, 9)

    def l_foot(pred):
        return float(motion_losses(feats, feats, pred, pos, feats, feats, key, valid)["l_foot"])

    slide = pos + torch.arange(T)[None, :, None, None] * torch.tensor([0.02, 0.0, 0.0])  # 2 cm per frame
    assert "l_foot" in LOSS_TERMS
    assert l_foot(pos) < 0.006  # real planted toes move about 4 mm per frame (0.06 m/s)
    assert abs(l_foot(slide) - 0.02) < 0.003
    assert l_foot(pos * torch.tensor([1.0, 1.0, 3.0])) > 2 * l_foot(pos)  # a longer stride slides the planted toes

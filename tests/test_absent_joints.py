"""Body joints a retargeted clip lacks (issue 27/28): ``Dataset.sequence_present`` / ``Batch.joint_present`` from
meta.json's ``absent_joints``, kept right under mirroring, arm mixing and time warps, and left out of every training
loss term (``motion_losses(joint_weight=...)``) and of the residual scale. Real clips; the other rigs are the walk
and the kick renamed Mixamo-style with joints dropped (a left toe, both hands)."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import tiny_config
from kinetween.config import apply_overrides
from kinetween.data.bvh import load_bvh, save_bvh
from kinetween.data.dataset import (_batch, arm_columns, clip_joint_present, dataset_mirror, draw_batch,
                                    iterate_windows, load_dataset)
from kinetween.data.features import body_subtree, canonicalize_window, features_to_positions
from kinetween.data.motion import Motion
from kinetween.data.prepare import prepare
from kinetween.data.skeleton import Skeleton
from kinetween.diffusion.conditioning import fit_residual_scale
from kinetween.errors import DatasetError
from kinetween.training.losses import LOSS_TERMS, joint_loss_weights, motion_losses
from test_retarget import MIXAMO, rename

REAL = Path(__file__).parent / "fixtures" / "real"
NO_TOE = "zz_rig_no_toe_l.bvh"  # the walk without Toes_L
NO_HANDS = "zz_rig_handless.bvh"  # the kick without Hand_L / Hand_R (a training clip)


def drop_leaves(m: Motion, drop: set) -> Motion:
    """The motion without the leaf joints ``drop``; a dropped joint's offset becomes its parent's End Site."""
    sk = m.skeleton
    keep = [j for j, n in enumerate(sk.names) if n not in drop]
    where = {o: i for i, o in enumerate(keep)}
    assert all(sk.parents[j] < 0 or sk.parents[j] in where for j in keep), "only leaves can be dropped"
    ends = {where[j]: e for j, e in sk.end_sites.items() if j in where}
    ends.update({where[sk.parents[j]]: sk.offsets[j] for j, n in enumerate(sk.names) if n in drop})
    new = Skeleton(tuple(sk.names[j] for j in keep), tuple(where.get(sk.parents[j], -1) for j in keep),
                   sk.offsets[keep], tuple(sk.channels[j] for j in keep), ends)
    return Motion(new, m.fps, m.local_rotations[:, keep], m.local_positions[:, keep])


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    src = tmp_path_factory.mktemp("src")
    for p in REAL.glob("*.bvh"):
        shutil.copy(p, src / p.name)
    save_bvh(rename(drop_leaves(load_bvh(REAL / "dataset-1_walk_happy_002.bvh"), {"Toes_L"}), MIXAMO), src / NO_TOE)
    save_bvh(rename(drop_leaves(load_bvh(REAL / "dataset-1_kick_normal_001.bvh"), {"Hand_L", "Hand_R"}), MIXAMO),
             src / NO_HANDS)
    out = tmp_path_factory.mktemp("ds") / "ds"
    summary = prepare(src, out, workers=1, progress=False)
    assert len(summary.retargeted) == 2
    return load_dataset(out)


def _clip(ds, name):
    return next(i for i, c in enumerate(ds.meta["clips"]) if c["path"] == name)


def _expected(ds, rows_split, rows):
    """Presence of window rows straight from meta.json: False exactly on the clip's absent joints."""
    names = ds.skeleton.names
    out = np.ones((len(rows), len(names)), dtype=bool)
    for i, r in enumerate(rows):
        clip = ds.meta["clips"][int(ds.arrays["sequence_clip"][ds.windows(rows_split)[r, 0]])]
        for n in clip.get("absent_joints", []):
            out[i, names.index(n)] = False
    return out


def _rows_of(ds, split, clip_name):
    c = _clip(ds, clip_name)
    return np.flatnonzero(ds.arrays["sequence_clip"][ds.windows(split)[:, 0]] == c)


def test_joint_present_is_false_exactly_on_a_clips_absent_joints(ds):
    assert ds.meta["clips"][_clip(ds, NO_TOE)]["absent_joints"] == ["Toes_L"]
    assert ds.meta["clips"][_clip(ds, NO_HANDS)]["absent_joints"] == ["Hand_L", "Hand_R"]
    assert set(ds.arrays) >= {"features", "sequence_clip"} and "joint_present" not in ds.arrays  # npz unchanged
    seen = set()
    for split in ("train", "val", "test"):
        got = np.concatenate([b.joint_present.numpy() for b in iterate_windows(ds, split, 16)] or
                             [np.ones((0, ds.skeleton.num_joints), bool)])
        assert got.dtype == bool and got.shape == (len(ds.windows(split)), ds.skeleton.num_joints)
        np.testing.assert_array_equal(got, _expected(ds, split, np.arange(len(got))))
        seen |= {tuple(np.asarray(ds.skeleton.names)[~row]) for row in got}
    assert seen == {(), ("Toes_L",), ("Hand_L", "Hand_R")}  # both rigs' windows and the body's, all scored right


def test_a_dataset_without_absent_joints_loads_as_before_and_a_bad_name_is_named(ds, tmp_path):
    out = tmp_path / "old"
    shutil.copytree(ds.path, out)
    meta = json.loads((out / "meta.json").read_text())
    for c in meta["clips"]:  # an older dataset's entries: no absent_joints
        c.pop("absent_joints", None)
    (out / "meta.json").write_text(json.dumps(meta))
    old = load_dataset(out)  # same arrays, same data hash
    assert old.meta["data_hash"] == ds.meta["data_hash"] and old.sequence_present.all()
    assert draw_batch(old, "train", 8, np.random.default_rng(0)).joint_present.all()
    meta["clips"][0]["absent_joints"] = ["Tail"]
    (out / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"meta\.json: clip 0 .*absent joint 'Tail' is not a joint"):
        load_dataset(out)
    assert clip_joint_present({"clips": [{"path": "a"}]}, ds.skeleton).all()


def test_mirroring_swaps_the_mask_and_time_warps_keep_it(ds):
    split = ds.meta["clips"][_clip(ds, NO_TOE)]["split"]
    rows = _rows_of(ds, split, NO_TOE)
    subset = np.concatenate([rows, np.setdiff1d(np.arange(len(ds.windows(split))), rows)[:len(rows)]])
    mirror = dataset_mirror(ds)
    names = list(ds.skeleton.names)
    plain = draw_batch(ds, split, 32, np.random.default_rng(4), subset=subset)
    flipped = draw_batch(ds, split, 32, np.random.default_rng(4), subset=subset, mirror=mirror, mirror_prob=1.0)
    assert torch.equal(plain.index, flipped.index)
    np.testing.assert_array_equal(plain.joint_present.numpy(), _expected(ds, split, plain.index.numpy()))
    ours = np.isin(plain.index.numpy(), rows)
    assert ours.any() and (~ours).any()
    absent = lambda b: {tuple(names[j] for j in np.flatnonzero(~r)) for r in b.joint_present[ours].numpy()}  # noqa
    assert absent(plain) == {("Toes_L",)} and absent(flipped) == {("Toes_R",)}  # a left-only absence goes right
    assert flipped.joint_present[~ours].all()
    half = draw_batch(ds, split, 64, np.random.default_rng(5), subset=subset, mirror=mirror, mirror_prob=0.5)
    left = ~half.joint_present[:, names.index("Toes_L")]
    right = ~half.joint_present[:, names.index("Toes_R")]
    assert left.any() and right.any() and not (left & right).any()
    warped = draw_batch(ds, split, 32, np.random.default_rng(6), subset=subset, time_warp=2.0, time_warp_prob=1.0)
    np.testing.assert_array_equal(warped.joint_present.numpy(), _expected(ds, split, warped.index.numpy()))


def test_arm_mixing_carries_the_sources_arm_presence(ds):
    split = ds.meta["clips"][_clip(ds, NO_HANDS)]["split"]
    rows = _rows_of(ds, split, NO_HANDS)
    subset = np.concatenate([rows, np.setdiff1d(np.arange(len(ds.windows(split))), rows)[:2 * len(rows)]])
    cols = arm_columns(ds)
    arms = sorted({ds.layout.feature_joints[(c - 3) // 6] for c in cols})
    rest = np.setdiff1d(np.arange(ds.skeleton.num_joints), arms)
    B = 48
    plain = draw_batch(ds, split, B, np.random.default_rng(7), subset=subset)
    mixed = draw_batch(ds, split, B, np.random.default_rng(7), subset=subset, arm_mix_prob=1.0, arm_cols=cols)
    pp, mp = plain.joint_present.numpy(), mixed.joint_present.numpy()
    np.testing.assert_array_equal(mp[:, rest], pp[:, rest])  # hips, spine, head, legs: its own
    changed = 0
    for i in range(B):
        sources = [j for j in range(B) if torch.equal(mixed.features[i][..., cols], plain.features[j][..., cols])]
        assert sources and all(np.array_equal(mp[i, arms], pp[j, arms]) for j in sources)
        changed += not np.array_equal(mp[i, arms], pp[i, arms])
    assert changed >= 4  # hands-less windows took real hands, and whole ones took the neutral hands


def test_joint_loss_weights_drop_an_inner_joints_subtree_positions(ds):
    names, parents, layout = list(ds.skeleton.names), ds.skeleton.parents, ds.layout
    w = torch.ones(2, len(names))
    w[1, names.index("LowerLeg_L")] = 0
    feat, rot, pos = joint_loss_weights(w, layout, parents)
    sub = [names[j] for j in body_subtree(parents, layout.trajectory_joint)]
    assert pos.shape == (2, len(sub)) and pos[0].all()
    assert {sub[k] for k in np.flatnonzero(pos[1].numpy() == 0)} == {"LowerLeg_L", "Foot_L", "Toes_L"}
    slot = layout.feature_joints.index(names.index("LowerLeg_L"))
    zero = np.flatnonzero(feat[1].numpy() == 0)
    np.testing.assert_array_equal(zero, 3 + 6 * slot + np.arange(6))  # its own 6D only
    assert torch.equal(rot, feat[:, 3:]) and feat.shape == (2, layout.feature_dim)


def _terms_inputs(ds, toe_turn: float = 0.0):
    """The windows of the toe-less clip and body windows, their canonical features as the truth, a prediction with
    noise, and up to ``toe_turn`` radians more on Toes_L's predicted rotation (and a wobble of its predicted position)."""
    split = ds.meta["clips"][_clip(ds, NO_TOE)]["split"]
    rows = np.concatenate([_rows_of(ds, split, NO_TOE)[:3], np.setdiff1d(
        np.arange(len(ds.windows(split))), _rows_of(ds, split, NO_TOE))[:3]])
    b = _batch(ds, split, rows, ds.window)
    canon = canonicalize_window(b.features, b.yaw, 0, ds.layout)
    g = torch.Generator().manual_seed(0)
    pred = canon.clone()
    pred[..., 3:] += 0.05 * torch.randn(pred[..., 3:].shape, generator=g)
    pred[..., :3] += 2.0 * torch.randn(pred[..., :3].shape, generator=g)
    slot = ds.layout.feature_joints.index(ds.skeleton.names.index("Toes_L"))
    lacking = ~b.joint_present[:, ds.skeleton.names.index("Toes_L")]  # only the windows without the toe change
    angle = toe_turn * torch.sin(torch.arange(pred.shape[1]) * 0.5)  # a turn that changes: velocities change too
    c, s = torch.cos(angle), torch.sin(angle)
    col = 3 + 6 * slot  # 6D = first two columns of the matrix, by rows: turn both about x
    for k in (0, 1):
        y, z = pred[lacking, :, col + 2 + k].clone(), pred[lacking, :, col + 4 + k].clone()
        pred[lacking, :, col + 2 + k], pred[lacking, :, col + 4 + k] = c * y - s * z, s * y + c * z
    norm, parents = ds.normalizer, ds.skeleton.parents
    pos = lambda f: features_to_positions(f, ds.layout, parents) * 0.01  # noqa: E731
    keys = torch.zeros(b.pad_mask.shape, dtype=torch.bool)
    keys[:, [0, 10, 40]] = True
    scale = torch.ones(pos(canon).shape[-2], 3)
    pos_pred = pos(pred)  # a leaf's own rotation moves no FK position: its predicted position moves on its own
    toe = body_subtree(parents, ds.layout.trajectory_joint).index(ds.skeleton.names.index("Toes_L"))
    pos_pred[lacking, :, toe, :] += toe_turn * 0.05 * torch.sin(torch.arange(pos_pred.shape[1]) * 0.7)[:, None]
    args = (norm.normalize(pred), norm.normalize(canon), pos_pred, pos(canon), pred[..., 3:], canon[..., 3:], keys,
            ~b.pad_mask, None, scale)
    return args, b.joint_present


def _losses(args, present, ds):
    return motion_losses(*args, joint_weight=present, layout=ds.layout, parents=ds.skeleton.parents)


def test_an_absent_joints_prediction_changes_no_term_with_the_mask(ds):
    (a, present), (b, _) = _terms_inputs(ds), _terms_inputs(ds, toe_turn=0.8)
    assert not present.all() and present.any(1).all()
    # the toe is planted in a walk, so l_foot sees it too: every term moves without the mask...
    moved = {k for k in LOSS_TERMS if _losses(a, None, ds)[k] != _losses(b, None, ds)[k]}
    assert moved == set(LOSS_TERMS)
    with_mask = _losses(a, present, ds), _losses(b, present, ds)
    for k in LOSS_TERMS:  # ...and none with it, to the bit
        assert torch.equal(with_mask[0][k], with_mask[1][k]), k
    assert any(with_mask[0][k] != _losses(a, None, ds)[k] for k in LOSS_TERMS)


def test_all_present_is_todays_numbers_and_weighted_means_divide_by_what_they_count(ds):
    args, present = _terms_inputs(ds)
    old = motion_losses(*args)
    for k, v in _losses(args, torch.ones_like(present), ds).items():
        assert torch.equal(v, old[k]), k
    # l_r with a window's Toes_L left out == the RMSE over exactly the other (window, frame, joint) numbers
    pos_pred, pos_true, valid = args[2], args[3], args[7]
    sub = body_subtree(ds.skeleton.parents, ds.layout.trajectory_joint)
    toe = sub.index(ds.skeleton.names.index("Toes_L"))
    keep = torch.ones(pos_pred.shape[:3], dtype=torch.bool)
    keep[~present[:, ds.skeleton.names.index("Toes_L")], :, toe] = False
    keep &= valid[..., None]
    se = (pos_pred - pos_true).pow(2).sum(-1)
    expected = (se[keep].sum() / (3 * keep.sum())).sqrt()
    assert _losses(args, present, ds)["l_r"].item() == pytest.approx(expected.item(), rel=1e-5)


def test_batch_losses_and_the_residual_scale_use_the_mask(ds):
    from kinetween.diffusion.schedule import make_schedule
    from kinetween.model.denoiser import Denoiser
    from kinetween.training.objective import batch_losses
    from kinetween.training.setup import fit_scale

    cfg = apply_overrides(tiny_config(), ["model.d_model=32", "model.ff_dim=64"])
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, feature_dim=ds.layout.feature_dim))
    torch.manual_seed(0)
    model, schedule = Denoiser(cfg.model).eval(), make_schedule(cfg.diffusion)
    split = ds.meta["clips"][_clip(ds, NO_TOE)]["split"]
    batch = _batch(ds, split, _rows_of(ds, split, NO_TOE)[:4], ds.window)
    whole = dataclasses.replace(batch, joint_present=torch.ones_like(batch.joint_present))

    def terms(b):
        with torch.no_grad():
            return batch_losses(model, b, cfg, ds, schedule, np.random.default_rng(1), torch.Generator().manual_seed(1))

    a, b = terms(batch), terms(whole)
    assert a["l_g"] != b["l_g"] and a["l_r"] != b["l_r"]  # the mask reached the losses
    # the residual scale leaves the absent joints' columns out: with the mask only their numbers change
    res = apply_overrides(cfg, ["model.parameterization=residual", "train.residual_scaling=true"])
    scale = fit_scale(res, ds, np.random.default_rng(0), batches=4)
    unmasked = fit_scale(res, dataclasses.replace(ds, sequence_present=None), np.random.default_rng(0), batches=4)
    names = ds.skeleton.names
    absent = [3 + 6 * ds.layout.feature_joints.index(names.index(n)) + k
              for n in ("Toes_L", "Hand_L", "Hand_R") for k in range(6)]
    others = np.setdiff1d(np.arange(ds.layout.feature_dim), absent)
    np.testing.assert_allclose(scale[others], unmasked[others], rtol=1e-5)
    assert np.abs(scale[absent] - unmasked[absent]).max() > 1e-3
    # per-number weights: equal to the per-frame ones when every column counts; a column weighing 0 is ignored
    g = torch.Generator().manual_seed(0)
    r, w = torch.randn(5, 1, 4, generator=g), torch.rand(5, 1, generator=g)
    np.testing.assert_allclose(fit_residual_scale(r, w[..., None].expand(5, 1, 4)), fit_residual_scale(r, w),
                               rtol=1e-6)
    cw = w[..., None].expand(5, 1, 4).clone()
    cw[:2, :, 3] = 0
    r2 = r.clone()
    r2[:2, :, 3] = 100.0
    np.testing.assert_allclose(fit_residual_scale(r2, cw), fit_residual_scale(r, cw), rtol=1e-6)


# --------------------------------------------------------------------------------------- evaluation

def _bench(ds, split):
    from kinetween.evaluation.benchmark import CONTEXT, benchmark_windows, scored_joints

    rows = []
    w = benchmark_windows(ds, split, sources=rows)
    return w, rows, scored_joints(ds, split, rows), CONTEXT


def test_scoring_leaves_a_windows_absent_joints_out(ds):
    from kinetween.evaluation import metrics as M
    from kinetween.evaluation.benchmark import inbetweening_benchmark, score_transition
    from kinetween.evaluation.canonical import ScoredMotion, canonicalize, position_stats

    split = ds.meta["clips"][_clip(ds, NO_TOE)]["split"]
    w, rows, present, context = _bench(ds, split)
    names = list(ds.skeleton.names)
    lacking = np.isin(rows, _rows_of(ds, split, NO_TOE))
    assert lacking.any() and (~lacking).any() and present is not None
    np.testing.assert_array_equal(present, _expected(ds, split, rows))  # a leaf: only itself is left out
    x = w[:, :context + 31].double()
    truth = canonicalize(x, ds.layout, ds.skeleton, reference_index=context - 1)
    g = np.random.default_rng(0)
    noisy = ScoredMotion(truth.positions + g.normal(0, 2.0, truth.positions.shape),
                         truth.quats + g.normal(0, 0.05, truth.quats.shape), truth.moving)
    toe = names.index("Toes_L")
    wrong = ScoredMotion(noisy.positions.copy(), noisy.quats.copy(), truth.moving)
    wrong.positions[lacking, :, toe] += 30.0  # the absent toe 30 cm off, its rotation turned
    wrong.quats[lacking, :, toe] = wrong.quats[lacking, :, toe][..., [3, 2, 1, 0]]
    frames = slice(context, context + 30)
    mean, std = position_stats(ds, "train", context - 1, 64)
    a, b = (score_transition(s, truth, frames, mean, std, present) for s in (noisy, wrong))
    assert a == b  # every score, to the bit
    plain_a, plain_b = (score_transition(s, truth, frames, mean, std) for s in (noisy, wrong))
    assert all(plain_a[k] != plain_b[k] for k in plain_a) and plain_a != a
    ones = np.ones_like(present)
    assert score_transition(noisy, truth, frames, mean, std, ones) == pytest.approx(plain_a, rel=1e-12)
    # (a dataset without absent joints gives present=None below: today's code path, today's numbers)
    keep = present[:, list(truth.moving)]
    d = np.linalg.norm(noisy.positions[:, frames] - truth.positions[:, frames], axis=-1)[:, :, list(truth.moving)]
    assert a["mpe"] == pytest.approx(d[np.broadcast_to(keep[:, None], d.shape)].mean(), rel=1e-12)
    with pytest.raises(M.MetricError, match="no joint"):
        M.mean_position_error(noisy.positions[:1], truth.positions[:1], np.zeros((1, len(names)), bool))
    bench = inbetweening_benchmark(None, ds, w, (mean, std), present=present)["inbetweening"]
    assert np.isfinite(bench["interpolation"]["30"]["l2p"])
    whole = dataclasses.replace(ds, sequence_present=np.ones_like(ds.sequence_present))
    assert _bench(whole, split)[2] is None and _bench(dataclasses.replace(ds, sequence_present=None), split)[2] is None


def test_a_bvh_folder_of_another_rig_is_scored_without_its_absent_joints(model, tmp_path):
    from kinetween.evaluation.benchmark import scored_joints
    from kinetween.evaluation.evaluate import load_test_data

    src = tmp_path / "clips"
    src.mkdir()
    shutil.copy(REAL / "dataset-2_walk-turn-left_elderly_005.bvh", src / "a_body.bvh")
    save_bvh(rename(drop_leaves(load_bvh(REAL / "dataset-1_walk_happy_002.bvh"), {"Toes_L"}), MIXAMO),
             src / "b_rig.bvh")
    ds, source = load_test_data(src, model)
    assert source == "bvh" and ds.meta["retargeted"] == {str(src / "b_rig.bvh"): ["Toes_L"]}
    names = list(ds.skeleton.names)
    assert ds.sequence_present[0].all() and np.flatnonzero(~ds.sequence_present[1]).tolist() == [names.index("Toes_L")]
    rows = np.arange(len(ds.windows("test")))
    present = scored_joints(ds, "test", rows)
    seq = ds.windows("test")[:, 0]
    assert (~present[seq == 1, names.index("Toes_L")]).all() and present[seq == 0].all()

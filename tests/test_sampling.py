"""In-betweening and stitching with a tiny model trained in the test run: key poses, lengths, seeds, samplers,
long outputs, the CLI forms and their errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import REAL
from kinetween.api import inbetween_clip, inbetween_poses, load_bvh, save_bvh, stitch
from kinetween.cli import main
from kinetween.data.kinematics import global_positions
from kinetween.errors import ConfigError, KeyframeError, KinetweenError
from kinetween.sampling.inbetween import SampleConfig

WALK = REAL / "dataset-1_walk_happy_002.bvh"
KICK = REAL / "dataset-1_kick_normal_001.bvh"
RUN = REAL / "dataset-2_run_active_001.bvh"
FAST = SampleConfig(sampler="ddim", num_inference_steps=5)


def _key_error_cm(out, clip15, keys):
    return np.abs(global_positions(out)[keys] - global_positions(clip15)[keys]).max()


def test_key_poses_are_kept_through_a_written_file(tiny_model, tmp_path):
    clip = load_bvh(WALK)
    keys = list(range(10)) + [40]
    [out] = inbetween_clip(tiny_model, clip, keys, config=FAST)
    save_bvh(out, tmp_path / "out.bvh")
    back = load_bvh(tmp_path / "out.bvh")
    assert back.num_frames == 41 and back.fps == tiny_model.fps  # by default the output ends at the last key
    assert _key_error_cm(back, clip.resample(tiny_model.fps), keys) < 1e-3
    assert back.skeleton.names == clip.skeleton.names and back.skeleton.channels == clip.skeleton.channels


def test_length_past_the_last_key_extrapolates_only_when_asked(tiny_model):
    clip = load_bvh(WALK)
    [short] = inbetween_clip(tiny_model, clip, [0, 1, 30], config=FAST)
    [longer] = inbetween_clip(tiny_model, clip, [0, 1, 30], length=50, config=FAST)
    assert (short.num_frames, longer.num_frames) == (31, 50)
    assert np.isfinite(global_positions(longer)).all()


def test_key_envelope_meets_key_poses_before_any_overwrite(tiny_model):
    """With the key envelope the model's own output equals the key poses at their frames (no final overwrite)."""
    import torch

    from kinetween.sampling.inbetween import generate

    assert tiny_model.config.model.key_envelope > 0
    known = torch.randn(3, 75, tiny_model.layout.feature_dim) * 0.1
    known[..., 3:] = torch.tensor([1.0, 0, 0, 1, 0, 0]).repeat(tiny_model.layout.feature_dim // 6)
    mask = torch.zeros(75, dtype=torch.bool)
    mask[[0, 1, 2, 40]] = True
    pre = generate(tiny_model, known, mask, torch.arange(75) > 40, FAST, torch.Generator().manual_seed(0))
    assert torch.allclose(pre[:, mask], known[:, mask], atol=1e-4)
    assert (pre[:, 5:35] - known[:, 5:35]).abs().max() > 1e-3  # and it did generate the rest


def test_same_seed_same_motion_other_seed_other_motion(tiny_model):
    clip = load_bvh(WALK)
    a = inbetween_clip(tiny_model, clip, [0, 40], seed=3, config=FAST)[0]
    b = inbetween_clip(tiny_model, clip, [0, 40], seed=3, config=FAST)[0]
    c = inbetween_clip(tiny_model, clip, [0, 40], seed=4, config=FAST)[0]
    pa, pb, pc = (global_positions(m) for m in (a, b, c))
    assert np.array_equal(pa, pb)
    assert np.abs(pa[5:35] - pc[5:35]).max() > 0.1


@pytest.mark.parametrize("sampler,steps", [("ddim", 4), ("ddpm", 0), ("paper", 0), ("dpmsolver", 4)])
def test_every_sampler_runs_and_keeps_keys(tiny_model, sampler, steps):
    clip = load_bvh(WALK)
    cfg = SampleConfig(sampler=sampler, num_inference_steps=steps or None, impute=sampler == "ddpm")
    outs = inbetween_clip(tiny_model, clip, [0, 1, 30], num_samples=2, config=cfg)
    assert len(outs) == 2
    for out in outs:
        assert np.isfinite(out.local_rotations).all()
        assert _key_error_cm(out, clip.resample(tiny_model.fps), [0, 1, 30]) < 1e-3


def test_output_length_and_a_sequence_longer_than_a_window(tiny_model):
    clip = load_bvh(KICK)  # 358 frames at 30 fps -> 179 at 15
    keys = [0, 60, 120, 170]
    [out] = inbetween_clip(tiny_model, clip, keys, length=178 + 1, config=FAST)
    assert out.num_frames == 179
    assert _key_error_cm(out, clip.resample(tiny_model.fps), keys) < 1e-3
    pos = global_positions(out)
    step = np.linalg.norm(np.diff(pos, axis=0), axis=-1).max(axis=1)  # per-frame largest joint move (cm)
    assert step.max() < 60, step.max()


def test_poses_form_places_each_pose(tiny_model, tmp_path):
    clip = load_bvh(WALK)
    poses = clip.slice(0, 3)
    outs = inbetween_poses(tiny_model, poses, [0, 30, 55], config=FAST)
    assert np.abs(global_positions(outs[0])[[0, 30, 55]] - global_positions(poses)).max() < 1e-3


def test_blend_spreads_a_key_correction_so_the_pop_shrinks():
    """blend_frames spreads the overwrite at a key over its neighbours (for models without the key envelope)."""
    import torch

    from kinetween.evaluation.metrics import velocity_pop
    from kinetween.sampling.inbetween import impose_keys

    T = 21
    t = torch.arange(T, dtype=torch.float32)
    generated = torch.stack([t, torch.zeros(T), torch.zeros(T)], -1)[None]  # a straight line, 1 unit per frame
    known = generated.clone()
    known[0, 10, 0] += 5.0  # the key pose sits 5 units off the generated motion
    mask = torch.zeros(T, dtype=torch.bool)
    mask[[0, 10, 20]] = True
    pops = {b: velocity_pop(impose_keys(generated, known, mask, b)[..., None, :].numpy(), mask[None].numpy())
            for b in (0, 3)}
    assert pops[3] < 0.5 * pops[0]
    assert torch.equal(impose_keys(generated, known, mask, 3)[:, mask], known[:, mask])


def test_stitch_has_no_jump_larger_than_the_clips_own(tiny_model):
    a, b = load_bvh(RUN), load_bvh(WALK)
    out = stitch(tiny_model, [a, b], transition=20, config=FAST)
    assert out.num_frames == a.num_frames + 20 + b.num_frames and out.fps == a.fps
    assert np.array_equal(out.local_rotations[:a.num_frames], a.local_rotations)
    pos = global_positions(out)
    jump = np.linalg.norm(np.diff(pos, axis=0), axis=-1).max(axis=1)
    own = max(np.linalg.norm(np.diff(global_positions(c), axis=0), axis=-1).max() for c in (a, b))
    seam = jump[a.num_frames - 2:a.num_frames + 22]
    assert seam.max() <= 1.5 * own, (seam.max(), own)


def test_cli_forms(tiny_checkpoint, tmp_path):
    ck = str(tiny_checkpoint)
    common = ["--checkpoint", ck, "--num-inference-steps", "4"]
    assert main(["inbetween", "--clip", str(WALK), "--keyframes", "0-9,40", "--out", str(tmp_path / "a.bvh"),
                 "--samples", "2", *common]) == 0
    assert (tmp_path / "a_0.bvh").exists() and (tmp_path / "a_1.bvh").exists()
    save_bvh(load_bvh(WALK).slice(0, 60, ).resample(15).slice(0, 3), tmp_path / "poses.bvh")
    assert main(["inbetween", "--poses", str(tmp_path / "poses.bvh"), "--at", "0,30,55", "--out",
                 str(tmp_path / "p.bvh"), "--fps", "30", *common]) == 0
    assert load_bvh(tmp_path / "p.bvh").fps == 30
    jobs = [{"clip": str(WALK), "start_frame": 10, "keyframes": "0,1,40", "out": str(tmp_path / "j1.bvh")},
            {"clip": str(RUN), "keyframes": [0, 30], "out": str(tmp_path / "j2.bvh")}]
    (tmp_path / "jobs.json").write_text(json.dumps(jobs))
    assert main(["inbetween", "--jobs", str(tmp_path / "jobs.json"), *common]) == 0
    assert (tmp_path / "j1.bvh").exists() and (tmp_path / "j2.bvh").exists()
    assert main(["stitch", str(RUN), str(WALK), "--transition", "16", "--out", str(tmp_path / "s.bvh"), *common]) == 0
    assert main(["inbetween", "--method", "interpolation", "--clip", str(WALK), "--keyframes", "0,40", "--out",
                 str(tmp_path / "i.bvh"), *common]) == 0


@pytest.mark.parametrize("args,needle", [
    (["--keyframes", "0,80", "--length", "75"], "outside"),
    (["--keyframes", "0,5,5"], "twice"),
    (["--keyframes", "0-39"], "more than"),
    (["--keyframes", "0,x"], "cannot read"),
    (["--keyframes", "0,70", "--length", "75", "--start-frame", "100"], "past the end"),
])
def test_cli_keyframe_errors_are_one_line_and_write_nothing(tiny_checkpoint, tmp_path, capsys, args, needle):
    out = tmp_path / "o.bvh"
    rc = main(["inbetween", "--clip", str(WALK), "--out", str(out), "--checkpoint", str(tiny_checkpoint), *args])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and needle in err and len(err.splitlines()) == 1 and err.startswith("kinetween: error:")
    assert not out.exists()


def test_checkpoint_and_skeleton_errors(tiny_checkpoint, tiny_model, tmp_path, capsys):
    rc = main(["inbetween", "--clip", str(RUN), "--keyframes", "0,10", "--out", str(tmp_path / "o.bvh"),
               "--checkpoint", str(tmp_path / "missing")])
    assert rc == 1 and "not a kinetween checkpoint" in capsys.readouterr().err
    clip = load_bvh(RUN)
    sk = clip.skeleton
    import dataclasses

    renamed = dataclasses.replace(sk, names=tuple("Pelvis" if n == "Hips" else n for n in sk.names))
    other = dataclasses.replace(clip, skeleton=renamed)
    # A renamed rig maps onto the model's body (data/retarget.py) and comes back on its own names, keys exact.
    [out] = inbetween_clip(tiny_model, other, [0, 10], config=FAST)
    assert out.skeleton.names == renamed.names
    assert _key_error_cm(out, other.resample(tiny_model.fps), [0, 10]) < 0.02  # 1e-4 of a 170 cm body
    nameless = dataclasses.replace(sk, names=tuple(f"j{i}" for i in range(len(sk.names))))
    with pytest.raises(KinetweenError, match="does not map onto the model's body"):
        inbetween_clip(tiny_model, dataclasses.replace(clip, skeleton=nameless), [0, 10], config=FAST)
    with pytest.raises(KeyframeError, match="poses"):
        inbetween_poses(tiny_model, clip.slice(0, 2), [0, 10, 20], config=FAST)


def test_cli_sampling_defaults_are_the_library_defaults():
    import dataclasses

    from kinetween.cli import build_parser

    p = build_parser()
    default = SampleConfig()
    cli_only = {"overlap"}  # not a CLI setting
    for argv in (["inbetween", "--clip", "x.bvh", "--keyframes", "0,10", "--out", "o.bvh"],
                 ["stitch", "a.bvh", "b.bvh", "--transition", "20", "--out", "o.bvh"], ["evaluate", "--data", "d"]):
        args = vars(p.parse_args(argv))
        for f in dataclasses.fields(SampleConfig):
            if f.name in cli_only or (f.name not in args and argv[0] == "evaluate" and f.name in ("impute", "bf16")):
                continue
            assert args[f.name] == getattr(default, f.name), (argv[0], f.name)
    assert (default.sampler, default.num_inference_steps, default.blend_frames) == ("ddim", 5, 0)


def test_noise_scale_is_a_temperature(tiny_model):
    """1 is the sampler's own N(0, I) start; 0 makes DDIM one motion whatever the seed; in between the motions
    spread less than at 1."""
    import torch

    from kinetween.sampling.inbetween import _start_noise

    own = torch.randn((2, 75, 9), generator=torch.Generator().manual_seed(5))
    assert torch.equal(_start_noise((2, 75, 9), SampleConfig(noise_scale=1.0), torch.Generator().manual_seed(5),
                                    "cpu"), own)
    assert torch.equal(_start_noise((2, 75, 9), SampleConfig(noise_scale=0.4), torch.Generator().manual_seed(5),
                                    "cpu"), own * 0.4)
    clip = load_bvh(WALK)

    def body(seed, scale):
        cfg = SampleConfig(sampler="ddim", num_inference_steps=5, noise_scale=scale)
        return global_positions(inbetween_clip(tiny_model, clip, [0, 40], seed=seed, config=cfg)[0])[5:35]

    cold_a, cold_b = body(3, 0.0), body(4, 0.0)
    assert np.allclose(cold_a, cold_b, atol=1e-4)
    hot_a, hot_b = body(3, 1.0), body(4, 1.0)
    warm_a, warm_b = body(3, 0.5), body(4, 0.5)
    spread = lambda a, b: np.abs(a - b).mean()  # noqa: E731
    assert spread(hot_a, hot_b) > 0.1
    assert 0.05 * spread(hot_a, hot_b) < spread(warm_a, warm_b) < 0.95 * spread(hot_a, hot_b)
    with pytest.raises(ConfigError, match="noise_scale"):
        SampleConfig(noise_scale=-0.5)

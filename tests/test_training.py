"""Losses, the training loop, checkpoints, resuming and DDP."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from conftest import tiny_config
from kinetween.config import apply_overrides, config_from_json, config_to_json, get_preset
from kinetween.errors import CheckpointError, ConfigError
from kinetween.training.checkpoint import load_model
from kinetween.training.loop import lr_at, train
from kinetween.training.losses import LOSS_TERMS, masked_rmse, motion_losses


def _terms(err: float):
    g = torch.Generator().manual_seed(0)
    B, T, J = 2, 12, 5
    x0, pos, rot = torch.randn(B, T, 9, generator=g), torch.randn(B, T, J, 3, generator=g), torch.randn(B, T, 6, generator=g)
    keys = torch.zeros(B, T, dtype=torch.bool)
    keys[:, [0, 5]] = True
    valid = torch.ones(B, T, dtype=torch.bool)
    valid[1, 9:] = False
    noise = lambda x: x + err * torch.randn(x.shape, generator=g)
    scale = torch.full((J, 3), 1.0)
    return motion_losses(noise(x0), x0, noise(pos), pos, noise(rot), rot, keys, valid, position_scale=scale)


def test_each_loss_is_zero_for_the_truth_and_grows_with_error():
    zero, small, large = _terms(0.0), _terms(0.1), _terms(1.0)
    for k in LOSS_TERMS:
        if k == "l_foot":  # scores the prediction's slide where the truth is planted, not a difference to the
            continue       # truth: tests/test_losses_contact.py
        assert zero[k].item() < 1e-5, k
        assert 0.03 < small[k].item() < large[k].item(), k


def test_padded_frames_do_not_count():
    a, b = torch.zeros(1, 4, 3), torch.zeros(1, 4, 3)
    b[0, 3] = 100.0
    valid = torch.tensor([[True, True, True, False]])
    assert masked_rmse(a, b, valid).item() < 1e-5
    assert masked_rmse(a, b, torch.ones_like(valid)).item() == pytest.approx(50.0, rel=1e-4)


def test_learning_rate_warms_up_then_decays():
    cfg = get_preset("small").train
    lrs = [lr_at(s, cfg) for s in (0, cfg.warmup_steps - 1, cfg.warmup_steps, cfg.steps // 2, cfg.steps)]
    assert lrs[0] < lrs[1] <= cfg.lr and lrs[2] == pytest.approx(cfg.lr)
    assert lrs[3] < lrs[2] and lrs[4] == pytest.approx(cfg.lr * cfg.min_lr_ratio)


def test_config_overrides_and_json_round_trip():
    cfg = apply_overrides(get_preset("small"), ["model.d_model=128", "train.losses.l_c=2.5", "train.bf16=false"])
    assert (cfg.model.d_model, cfg.train.losses.l_c, cfg.train.bf16) == (128, 2.5, False)
    assert config_from_json(config_to_json(cfg)) == cfg
    with pytest.raises(ConfigError, match="model.dmodel"):
        apply_overrides(cfg, ["model.dmodel=3"])
    with pytest.raises(ConfigError, match="expected a int"):
        apply_overrides(cfg, ["model.d_model=big"])
    assert apply_overrides(cfg, ["train.time_warp=1.5"]).train.time_warp == 1.5
    assert apply_overrides(cfg, ["train.balance_contents=0.5"]).train.balance_contents == 0.5
    assert apply_overrides(cfg, ["train.arm_mix_prob=0.25"]).train.arm_mix_prob == 0.25
    for bad in ("train.time_warp=0.5", "train.time_warp=9", "train.time_warp_prob=1.5", "train.balance_contents=2",
                "train.balance_contents=-0.5", "train.arm_mix_prob=1.5", "train.arm_mix_prob=-0.1"):
        with pytest.raises(ConfigError, match=bad.split("=")[0]):
            apply_overrides(cfg, [bad])


def test_paper_preset_keeps_the_papers_choices():
    cfg = get_preset("paper")
    m = cfg.model
    assert (m.d_model, m.ff_dim, m.num_heads, m.context_layers, m.denoiser_layers, m.dropout) == (512, 2048, 8, 6, 6, 0.1)
    assert m.parameterization == "direct" and cfg.train.batch_size == 128
    assert (cfg.diffusion.num_steps, cfg.diffusion.beta_schedule) == (300, "linear")
    assert cfg.train.keyframe_mixture == {"random": 1.0}
    t = cfg.train  # every departure of the Quality work is off in the paper preset
    assert (t.loss_frames, t.lafan_fraction, t.residual_scaling, m.key_envelope) == ("all", 0.0, False, 0.0)
    assert t.losses.l_c == 1.0


def test_best_checkpoint_is_chosen_by_the_validation_benchmark(sample_dataset, tmp_path):
    scores = iter([3.0, 1.0, 2.0])
    seen = []

    def bench(model, dataset):
        seen.append(model.residual_scale is not None)
        return {"score": next(scores), "ratio_5": 1.0, "ratio_15": 1.0, "ratio_30": 1.0, "pop": 1.0}

    cfg = tiny_config(6, eval_every=2, select_on="benchmark")
    train(cfg, sample_dataset, tmp_path / "run", progress=False, val_benchmark=bench)
    best = json.loads((tmp_path / "run" / "best" / "config.json").read_text())
    assert best["info"]["step"] == 4 and best["info"]["best_val"] == 1.0 and all(seen)
    assert len(best["data"]["residual_scale"]) == best["config"]["model"]["feature_dim"]
    model = load_model(tmp_path / "run" / "best")
    assert model.residual_scale.shape == (best["config"]["model"]["feature_dim"],)
    with pytest.raises(ConfigError, match="val_benchmark"):
        train(cfg, sample_dataset, tmp_path / "other", progress=False)


def test_tiny_model_learns(sample_dataset):
    """The tiny model overfits four real windows through the real loss: the loss falls by a large factor."""
    from kinetween.data.dataset import draw_batch, load_dataset
    from kinetween.diffusion.schedule import make_schedule
    from kinetween.model.denoiser import Denoiser
    from kinetween.training.objective import batch_losses

    torch.manual_seed(0)
    ds = load_dataset(sample_dataset)
    cfg = apply_overrides(tiny_config(), ["model.parameterization=direct", "model.d_model=64", "model.ff_dim=128"])
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, feature_dim=ds.layout.feature_dim))
    model, schedule = Denoiser(cfg.model), make_schedule(cfg.diffusion)
    batch = draw_batch(ds, "train", 4, np.random.default_rng(0), random_yaw=False)
    opt = torch.optim.Adam(model.parameters(), lr=5e-3)

    def loss_now(seed):
        with torch.no_grad():
            model.eval()
            gen = torch.Generator().manual_seed(seed)
            return np.mean([batch_losses(model, batch, cfg, ds, schedule, np.random.default_rng(seed + k), gen)["loss"].item()
                            for k in range(4)])

    before = loss_now(1)
    rng = np.random.default_rng(2)
    for _ in range(40):  # the loss is down to 0.22x by step 40 (measured); 0.5x asserted
        model.train()
        loss = batch_losses(model, batch, cfg, ds, schedule, rng)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = loss_now(1)
    assert after < before / 2, (before, after)


def test_training_writes_log_and_plot(tiny_checkpoint):
    run = tiny_checkpoint.parent
    rows = (run / "log.csv").read_text().splitlines()
    assert rows[0].startswith("step,lr,loss,l_g,l_r,l_c,l_r_vel,l_p_vel,l_p_acc,l_p_scored,l_foot,val_loss")
    val = rows[0].split(",").index("val_loss")
    assert len(rows) > 10 and any(r.split(",")[val] for r in rows[1:])
    assert (run / "loss.png").stat().st_size > 1000


def test_save_load_gives_identical_outputs(tiny_checkpoint, tiny_model):
    again = load_model(tiny_checkpoint)
    g = torch.Generator().manual_seed(1)
    D, T = tiny_model.layout.feature_dim, tiny_model.window
    x = torch.randn(2, T, D, generator=g)
    t = torch.tensor([3, 40])
    keys = torch.zeros(2, T, dtype=torch.bool)
    keys[:, [0, 30]] = True
    with torch.no_grad():
        a = tiny_model.denoiser(x, t, x * keys[..., None], keys, baseline=x)
        b = again.denoiser(x, t, x * keys[..., None], keys, baseline=x)
    assert torch.equal(a, b)


def test_missing_or_corrupt_checkpoint_is_a_clean_error(tmp_path, tiny_checkpoint):
    with pytest.raises(CheckpointError, match="no config.json"):
        load_model(tmp_path)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_bytes((tiny_checkpoint / "config.json").read_bytes())
    (bad / "model.safetensors").write_bytes(b"not weights")
    with pytest.raises(CheckpointError, match="model.safetensors"):
        load_model(bad)


def test_interrupted_and_resumed_run_matches_an_uninterrupted_one(sample_dataset, tmp_path):
    cfg = tiny_config(12, eval_every=4, log_every=2)  # stopped between two logs and two validations, resumed past both
    train(cfg, sample_dataset, tmp_path / "straight", progress=False)
    first = train(cfg, sample_dataset, tmp_path / "split", progress=False, stop_after=5)
    assert first.interrupted and first.step == 5
    train(cfg, sample_dataset, tmp_path / "split", resume=True, progress=False)
    a = load_file(str(tmp_path / "straight" / "last" / "train_state.safetensors"))
    b = load_file(str(tmp_path / "split" / "last" / "train_state.safetensors"))
    for k in a:
        if k.startswith("model."):
            assert torch.equal(a[k], b[k]), k
    ema_a = load_file(str(tmp_path / "straight" / "last" / "model.safetensors"))
    ema_b = load_file(str(tmp_path / "split" / "last" / "model.safetensors"))
    assert all(torch.equal(ema_a[k], ema_b[k]) for k in ema_a)


def test_second_train_without_resume_refuses(sample_dataset, tmp_path):
    cfg = tiny_config(2, eval_every=2)
    train(cfg, sample_dataset, tmp_path / "run", progress=False)
    before = (tmp_path / "run" / "last" / "model.safetensors").read_bytes()
    with pytest.raises(ConfigError, match="--resume"):
        train(cfg, sample_dataset, tmp_path / "run", progress=False)
    assert (tmp_path / "run" / "last" / "model.safetensors").read_bytes() == before


@pytest.mark.multiprocess
def test_two_process_gloo_run_keeps_ranks_identical(sample_dataset, tmp_path):
    check = tmp_path / "check.py"
    check.write_text(f"""
import dataclasses, numpy as np, torch, torch.distributed as dist
from kinetween.config import get_preset
from kinetween.training import loop
cfg = get_preset("tiny")
cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=4, eval_every=4, num_threads=1))
orig = torch.nn.parallel.DistributedDataParallel
holder = {{}}
class Spy(orig):
    def __init__(self, module, *a, **k):
        super().__init__(module, *a, **k)
        holder["m"] = module
torch.nn.parallel.DistributedDataParallel = Spy
loop.train(cfg, {str(sample_dataset)!r}, {str(tmp_path / 'run')!r}, progress=False)
flat = torch.cat([p.detach().flatten() for p in holder["m"].parameters()])
np.save({str(tmp_path)!r} + f"/rank{{dist.get_rank()}}.npy", flat.numpy())
""")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    res = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port=29517",
                          str(check)], capture_output=True, text=True, timeout=180, env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    w0, w1 = (np.load(tmp_path / f"rank{r}.npy") for r in (0, 1))
    assert np.array_equal(w0, w1)
    meta = json.loads((tmp_path / "run" / "last" / "config.json").read_text())
    assert meta["info"]["world_size"] == 2 and meta["info"]["step"] == 4


def test_acceleration_term_sees_the_pop_that_velocity_terms_miss():
    """A kink at a key pose and a ramp through it have the same velocity errors; only the kink is a pop."""
    B, T, J = 1, 9, 2
    k = 4
    t = torch.arange(T, dtype=torch.float32)
    pos = torch.zeros(B, T, J, 3)
    keys = torch.zeros(B, T, dtype=torch.bool)
    keys[0, k] = True
    valid = torch.ones(B, T, dtype=torch.bool)
    x0, rot = torch.zeros(B, T, 3), torch.zeros(B, T, 6)
    kink = pos + (t - k).abs()[None, :, None, None] * 0.01
    ramp = pos + (t - k)[None, :, None, None] * 0.01
    a = motion_losses(x0, x0, kink, pos, rot, rot, keys, valid)
    b = motion_losses(x0, x0, ramp, pos, rot, rot, keys, valid)
    assert a["l_p_vel"].item() == pytest.approx(b["l_p_vel"].item())
    assert b["l_p_acc"].item() < 1e-5 < a["l_p_acc"].item()


def test_paper_and_old_checkpoints_have_no_acceleration_term(tiny_checkpoint):
    assert get_preset("paper").train.losses.l_p_acc == 0.0
    saved = json.loads((tiny_checkpoint / "config.json").read_text())["config"]
    del saved["train"]["losses"]["l_p_acc"]  # a checkpoint written before the term existed
    assert config_from_json(saved).train.losses.l_p_acc == 0.0


def test_fine_tuning_starts_from_the_checkpoints_weights(tiny_checkpoint, tiny_model, sample_dataset, tmp_path):
    from kinetween.data.dataset import load_dataset
    from kinetween.model.denoiser import Denoiser
    from kinetween.training.setup import init_weights

    ds = load_dataset(sample_dataset)
    cfg = tiny_model.config
    model, ema = Denoiser(cfg.model), Denoiser(cfg.model)
    init_weights(model, ema, tiny_checkpoint, cfg, ds)
    ref = tiny_model.denoiser.state_dict()
    assert all(torch.equal(model.state_dict()[k], ref[k]) and torch.equal(ema.state_dict()[k], ref[k]) for k in ref)
    wider = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, d_model=cfg.model.d_model * 2))
    with pytest.raises(ConfigError, match="model.d_model"):
        init_weights(Denoiser(wider.model), Denoiser(wider.model), tiny_checkpoint, wider, ds)
    other_curve = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, baseline="hermite"))
    init_weights(Denoiser(other_curve.model), Denoiser(other_curve.model), tiny_checkpoint, other_curve, ds)
    with pytest.raises(ConfigError, match="not a checkpoint"):
        init_weights(model, ema, tmp_path, cfg, ds)
    # a fine-tuning run: step 0, its own schedule; the residual scale refitted, as the same settings fitted it
    run = train(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=3, eval_every=3)), sample_dataset,
                tmp_path / "ft", progress=False, init_from=tiny_checkpoint)
    saved = json.loads((tmp_path / "ft" / "last" / "config.json").read_text())
    assert run.step == 3 and np.allclose(saved["data"]["residual_scale"], tiny_model.residual_scale)


def test_fine_tuning_takes_the_checkpoints_model_settings(tiny_checkpoint, tmp_path):
    # `kinetween train --init CK --config small`: the preset's training settings, the checkpoint's model (the shipped
    # model is wider than the `small` preset), so the weights fit; --set model.* still applies on top.
    from kinetween.training.setup import resolve_config

    theirs = config_from_json(json.loads((tiny_checkpoint / "config.json").read_text())["config"]).model
    assert theirs != get_preset("small").model
    cfg = resolve_config("small", ["model.dropout=0.2"], init_from=tiny_checkpoint, steps=7)
    assert cfg.model == dataclasses.replace(theirs, dropout=0.2)
    assert cfg.train == dataclasses.replace(get_preset("small").train, steps=7)
    # not a checkpoint: the preset's model, and init_weights names the problem when the run starts
    assert resolve_config("small", init_from=tmp_path).model == get_preset("small").model


def test_an_older_runs_log_gets_the_new_columns(tmp_path):
    import csv

    from kinetween.training.runlog import _start_log

    log = tmp_path / "log.csv"
    log.write_text("step,loss,val_pop\n10,0.5,\n20,0.4,1.3\n")
    _start_log(log, ["step", "loss", "l_p_acc", "val_pop", "val_pop_keys"])
    rows = list(csv.DictReader(log.open()))
    assert list(rows[0]) == ["step", "loss", "l_p_acc", "val_pop", "val_pop_keys"]
    assert rows[1] == {"step": "20", "loss": "0.4", "l_p_acc": "", "val_pop": "1.3", "val_pop_keys": ""}


def test_augmentations_train_and_resume_exactly(sample_dataset, tmp_path):
    """Mirroring, time warp, content balancing and arm mixing change what the loop sees, and a run with them still
    resumes bit for bit."""
    cfg = tiny_config(steps=8, mirror_prob=0.5, time_warp=1.5, balance_contents=0.5, arm_mix_prob=0.5, eval_every=4)
    straight = train(cfg, sample_dataset, tmp_path / "straight", progress=False)
    train(cfg, sample_dataset, tmp_path / "split", progress=False, stop_after=3)
    resumed = train(cfg, sample_dataset, tmp_path / "split", resume=True, progress=False)
    a = load_file(str(tmp_path / "straight" / "last" / "model.safetensors"))
    b = load_file(str(tmp_path / "split" / "last" / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    plain = train(tiny_config(steps=8, eval_every=4), sample_dataset, tmp_path / "plain", progress=False)
    c = load_file(str(tmp_path / "plain" / "last" / "model.safetensors"))
    assert any(not torch.equal(a[k], c[k]) for k in a)
    assert straight.step == resumed.step == plain.step == 8


def test_scored_position_term_weighs_errors_as_l2p_does():
    """l_p_scored z-scores each joint coordinate as the benchmark's L2P: with a 2 cm vertical and a 40 cm
    horizontal std, a 1 cm error up counts 20 times a 1 cm error sideways; unscored joints count nothing."""
    B, T, J = 1, 6, 3
    keys = torch.zeros(B, T, dtype=torch.bool)
    keys[0, [0, 5]] = True
    valid = torch.ones(B, T, dtype=torch.bool)
    x0, rot, pos = torch.zeros(B, T, 3), torch.zeros(B, T, 6), torch.zeros(B, T, J, 3)
    scale = 1.0 / torch.tensor([[0.40, 0.02, 0.40], [0.40, 0.02, 0.40], [0.0, 0.0, 0.0]]).clamp(min=1e-9)
    scale[2] = 0.0  # a joint the benchmark does not score
    up, side, unscored = pos.clone(), pos.clone(), pos.clone()
    up[..., 0, 1] += 0.01
    side[..., 0, 0] += 0.01
    unscored[..., 2, :] += 1.0
    term = lambda p: motion_losses(x0, x0, p, pos, rot, rot, keys, valid, position_scale=scale)["l_p_scored"]  # noqa: E731
    assert term(up).item() == pytest.approx(20 * term(side).item(), rel=1e-4)
    assert term(up).item() == pytest.approx(0.5 / np.sqrt(J * 3), rel=1e-4)  # z-error 0.5 on one of J*3 values
    assert term(unscored).item() < 1e-5
    assert motion_losses(x0, x0, up, pos, rot, rot, keys, valid)["l_p_scored"].item() == 0.0  # no scale: off
    assert get_preset("paper").train.losses.l_p_scored == 0.0


def test_position_scale_is_the_benchmarks_z_scoring(sample_dataset, tmp_path):
    from kinetween.data.dataset import load_dataset
    from kinetween.data.features import body_subtree
    from kinetween.evaluation.evaluate import scored_position_std
    from kinetween.training.setup import position_scale

    ds = load_dataset(sample_dataset)
    on = apply_overrides(tiny_config(steps=3), ["train.losses.l_p_scored=1"])
    assert position_scale(tiny_config(steps=3), ds, scored_position_std) is None  # weight 0: nothing computed
    scale = position_scale(on, ds, scored_position_std)
    sub = body_subtree(ds.skeleton.parents, ds.layout.trajectory_joint)
    std = scored_position_std(ds)[sub]
    assert scale.shape == (len(sub), 3)
    np.testing.assert_allclose(scale.numpy(), 1.0 / (std * 0.01), rtol=1e-5)  # per metre, data in cm
    hips = ds.skeleton.names.index("Hips") if "Hips" in ds.skeleton.names else sub[0]
    h = scale[sub.index(hips)]
    assert h[1] > 3 * h[0] and h[1] > 3 * h[2]  # on real clips height weighs far more than travel
    with pytest.raises(ConfigError, match="position_std"):
        train(on, sample_dataset, tmp_path / "no_std", progress=False)
    run = train(on, sample_dataset, tmp_path / "run", progress=False, position_std=scored_position_std)
    assert run.step == 3 and not (tmp_path / "no_std" / "last").exists()


def test_residual_scale_is_fitted_on_scale_batches_batches(sample_dataset, monkeypatch):
    from kinetween.data.dataset import load_dataset
    from kinetween.training import setup

    drawn = []
    draw = setup.draw_batch
    monkeypatch.setattr(setup, "draw_batch", lambda *a, **k: drawn.append(a[2]) or draw(*a, **k))
    ds = load_dataset(sample_dataset)
    cfg = dataclasses.replace(tiny_config(), model=dataclasses.replace(tiny_config().model,
                                                                       feature_dim=ds.layout.feature_dim))
    assert get_preset("tiny").train.scale_batches == 2 and get_preset("small").train.scale_batches == 16
    scale = setup.fit_scale(cfg, ds, np.random.default_rng(0))
    assert drawn == [64, 64] and scale.shape == (ds.layout.feature_dim,) and np.all(scale > 0)
    more = setup.fit_scale(apply_overrides(cfg, ["train.scale_batches=3"]), ds, np.random.default_rng(0))
    assert len(drawn) == 5 and not np.allclose(more, scale)  # a third batch changes the fitted std
    with pytest.raises(ConfigError, match=r"train\.scale_batches: must be an integer >= 1"):
        apply_overrides(cfg, ["train.scale_batches=0"])

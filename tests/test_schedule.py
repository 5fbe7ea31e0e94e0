import numpy as np
import pytest
import torch

from kinetween.diffusion.schedule import DiffusionConfig, NoiseSchedule, make_betas, make_schedule
from kinetween.errors import ConfigError


def test_linear_default_reaches_pure_noise_at_300_steps():
    sch = make_schedule(DiffusionConfig())
    assert sch.num_steps == 300
    assert float(sch.alpha_bar[-1]) < 1e-3
    # the unscaled 1e-4…0.02 range leaves a visible amount of signal at T = 300
    unscaled = make_schedule(DiffusionConfig(scale_linear_to_steps=False))
    assert float(unscaled.alpha_bar[-1]) == pytest.approx(0.05, abs=0.005)
    assert float(unscaled.betas[0]) == pytest.approx(1e-4)
    assert float(sch.betas[0]) == pytest.approx(1e-4 * 1000 / 300)
    assert float(sch.betas[-1]) == pytest.approx(0.02 * 1000 / 300)


@pytest.mark.parametrize("name", ["linear", "cosine", "sigmoid"])
@pytest.mark.parametrize("scale", [True, False])
def test_schedules_are_monotone_and_in_unit_interval(name, scale):
    sch = make_schedule(DiffusionConfig(beta_schedule=name, scale_linear_to_steps=scale))
    for v in (sch.betas, sch.alphas, sch.alpha_bar):
        assert v.shape == (300,) and v.dtype == torch.float32
        assert bool(((v > 0) & (v < 1)).all())
    assert bool((torch.diff(sch.betas.double()) >= 0).all())
    assert bool((torch.diff(sch.alpha_bar.double()) < 0).all())


def test_derived_tensors_follow_their_definitions():
    sch = make_schedule(DiffusionConfig(beta_schedule="sigmoid"))
    b = sch.betas.double()
    ab = torch.cumprod(1 - b, 0)
    ab_prev = torch.cat([torch.ones(1, dtype=torch.float64), ab[:-1]])
    torch.testing.assert_close(sch.alphas.double(), 1 - b, rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(sch.alpha_bar.double(), ab, rtol=1e-5, atol=1e-9)
    torch.testing.assert_close(sch.alpha_bar_prev.double(), ab_prev, rtol=1e-5, atol=1e-9)
    torch.testing.assert_close(sch.posterior_variance.double(), b * (1 - ab_prev) / (1 - ab), rtol=1e-5, atol=1e-9)
    assert float(sch.posterior_variance[0]) == 0.0
    assert float(sch.alpha_bar_prev[0]) == 1.0


@pytest.mark.parametrize(
    "cfg, diffusers_kwargs",
    [
        (DiffusionConfig(), dict(beta_schedule="linear", beta_start=1e-4 / 0.3, beta_end=0.02 / 0.3)),
        (DiffusionConfig(scale_linear_to_steps=False), dict(beta_schedule="linear")),
        (DiffusionConfig(beta_schedule="cosine"), dict(beta_schedule="squaredcos_cap_v2")),
        (DiffusionConfig(beta_schedule="sigmoid", scale_linear_to_steps=False), dict(beta_schedule="sigmoid")),
        (DiffusionConfig(beta_schedule="sigmoid"), dict(beta_schedule="sigmoid", beta_start=1e-4 / 0.3,
                                                         beta_end=0.02 / 0.3)),
        (DiffusionConfig(num_steps=1000, beta_schedule="sigmoid", beta_start=2e-4, beta_end=0.03),
         dict(beta_schedule="sigmoid", beta_start=2e-4, beta_end=0.03)),
    ],
)
def test_betas_match_diffusers(cfg, diffusers_kwargs):
    from diffusers import DDPMScheduler

    ref = DDPMScheduler(num_train_timesteps=cfg.num_steps, **diffusers_kwargs)
    ours = make_schedule(cfg)
    torch.testing.assert_close(ours.betas, ref.betas, rtol=1e-5, atol=1e-8)
    torch.testing.assert_close(ours.alpha_bar, ref.alphas_cumprod, rtol=1e-4, atol=1e-8)


def test_add_noise_per_sample_t_matches_formula():
    sch = make_schedule()
    g = torch.Generator().manual_seed(3)
    x0 = torch.randn(5, 7, 3, generator=g)
    eps = torch.randn(5, 7, 3, generator=g)
    t = torch.tensor([0, 299, 150, 7, 150])
    x_t = sch.add_noise(x0, eps, t)
    assert x_t.shape == x0.shape
    for i, ti in enumerate(t.tolist()):
        ab = sch.alpha_bar[ti].double()
        expect = ab.sqrt() * x0[i].double() + (1 - ab).sqrt() * eps[i].double()
        torch.testing.assert_close(x_t[i].double(), expect, rtol=1e-6, atol=1e-6)
    # inputs untouched; a scalar t applies to every sample
    assert not torch.equal(x_t[0], x_t[4])
    torch.testing.assert_close(sch.add_noise(x0, eps, 150)[2], x_t[2])
    with pytest.raises(ValueError, match="batch"):
        sch.add_noise(x0, eps, torch.tensor([1, 2]))


def test_add_noise_matches_diffusers():
    from diffusers import DDPMScheduler

    sch = make_schedule()
    ref = DDPMScheduler(num_train_timesteps=300, trained_betas=sch.betas.numpy())
    g = torch.Generator().manual_seed(0)
    x0, eps = torch.randn(4, 10, 6, generator=g), torch.randn(4, 10, 6, generator=g)
    t = torch.tensor([3, 100, 250, 299])
    torch.testing.assert_close(sch.add_noise(x0, eps, t), ref.add_noise(x0, eps, t), rtol=1e-5, atol=1e-5)


def test_sample_timesteps_is_seeded_and_in_range():
    sch = make_schedule()
    a = sch.sample_timesteps(4096, torch.Generator().manual_seed(1))
    b = sch.sample_timesteps(4096, torch.Generator().manual_seed(1))
    c = sch.sample_timesteps(4096, torch.Generator().manual_seed(2))
    assert a.shape == (4096,) and a.dtype == torch.int64
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert int(a.min()) == 0 and int(a.max()) == 299  # both ends are drawn


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "300"])
def test_bad_num_steps_names_the_field(bad):
    with pytest.raises(ConfigError, match="num_steps"):
        DiffusionConfig(num_steps=bad)


def test_unknown_schedule_names_the_field_and_choices():
    with pytest.raises(ConfigError, match="beta_schedule.*linear, cosine, sigmoid"):
        DiffusionConfig(beta_schedule="quad")


def test_scaling_that_pushes_beta_past_one_is_rejected():
    with pytest.raises(ConfigError, match="beta_end"):
        DiffusionConfig(num_steps=10)  # 0.02 · 1000/10 = 2
    with pytest.raises(ConfigError, match="beta_start"):
        DiffusionConfig(beta_start=0.03, beta_end=0.02)
    # the fixes the message suggests work
    assert make_schedule(DiffusionConfig(num_steps=10, scale_linear_to_steps=False)).num_steps == 10
    assert float(make_schedule(DiffusionConfig(num_steps=10, beta_schedule="cosine")).alpha_bar[-1]) < 1e-3


def test_make_schedule_defaults_and_to():
    sch = make_schedule()
    assert isinstance(sch, NoiseSchedule) and sch.config == DiffusionConfig()
    moved = sch.to("cpu")
    assert torch.equal(moved.alpha_bar, sch.alpha_bar) and moved.config is sch.config
    np.testing.assert_allclose(make_betas(DiffusionConfig(scale_linear_to_steps=False)),
                               np.linspace(1e-4, 0.02, 300))
    with pytest.raises(ConfigError, match="DiffusionConfig"):
        make_schedule({"num_steps": 300})

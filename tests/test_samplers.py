import pytest
import torch

from kinetween.diffusion.samplers import (
    DDIMSampler,
    DDPMSampler,
    DPMSolverSampler,
    PaperSampler,
    StepOutput,
    make_sampler,
    make_timesteps,
    sample_loop,
)
from kinetween.diffusion.schedule import DiffusionConfig, make_schedule
from kinetween.errors import ConfigError

SCH = make_schedule()  # the paper's: T = 300, linear, scaled to reach ᾱ_T ≈ 0

# (name, kwargs, stochastic): every sampler configuration the tests loop over
CONFIGS = [
    ("ddpm", {}, True),
    ("ddpm", {"num_inference_steps": 40}, True),
    ("paper", {}, True),
    ("paper", {"renoise": True, "num_inference_steps": 30}, True),
    ("ddim", {"num_inference_steps": 25}, False),
    ("ddim", {"num_inference_steps": 7, "spacing": "leading"}, False),
    ("ddim", {"num_inference_steps": 20, "eta": 1.0}, True),
    ("dpmsolver", {"num_inference_steps": 10}, False),
    ("dpmsolver", {"num_inference_steps": 3}, False),
]
IDS = [f"{n}-{k}" for n, k, _ in CONFIGS]


def _inputs(seed, shape=(3, 6, 4)):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(shape, generator=g), torch.randn(shape, generator=g)


def test_ddpm_step_equals_diffusers_with_all_steps():
    from diffusers import DDPMScheduler

    ref = DDPMScheduler(num_train_timesteps=300, trained_betas=SCH.betas.numpy(), prediction_type="sample",
                        clip_sample=False, variance_type="fixed_small")
    # the same formulas with diffusers' ᾱ in float64: its float32 1 − ᾱ_t/ᾱ_{t−1} loses ~1e-4 relative near t = 0
    ref64 = DDPMScheduler(num_train_timesteps=300, trained_betas=SCH.betas.numpy(), prediction_type="sample",
                          clip_sample=False, variance_type="fixed_small")
    ref64.alphas_cumprod = torch.cumprod(1 - SCH.betas.double(), 0)
    ref64.one = torch.tensor(1.0, dtype=torch.float64)
    ours = DDPMSampler(SCH)
    assert ours.timesteps.tolist() == ref.timesteps.tolist() == list(range(299, -1, -1))
    for t in (299, 200, 57, 1, 0):
        x0_pred, x_t = _inputs(t)
        a = ours.step(x0_pred, t, x_t, generator=torch.Generator().manual_seed(t))
        b = ref.step(x0_pred, t, x_t, generator=torch.Generator().manual_seed(t))
        b64 = ref64.step(x0_pred, t, x_t, generator=torch.Generator().manual_seed(t))
        torch.testing.assert_close(a.prev_sample, b64.prev_sample, rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(a.prev_sample, b.prev_sample, rtol=1e-3, atol=2e-4)
        assert torch.equal(a.pred_original_sample, x0_pred)
    # an explicit noise= is the same draw as the generator's
    x0_pred, x_t = _inputs(9)
    noise = torch.randn(x_t.shape, generator=torch.Generator().manual_seed(5))
    a = ours.step(x0_pred, 100, x_t, noise=noise)
    b = ours.step(x0_pred, 100, x_t, generator=torch.Generator().manual_seed(5))
    assert torch.equal(a.prev_sample, b.prev_sample)


def test_strided_ddpm_equals_diffusers_trailing():
    from diffusers import DDPMScheduler

    ref = DDPMScheduler(num_train_timesteps=300, trained_betas=SCH.betas.numpy(), prediction_type="sample",
                        clip_sample=False, timestep_spacing="trailing")
    ref.set_timesteps(50)
    ours = DDPMSampler(SCH, num_inference_steps=50)
    assert ours.timesteps.tolist() == ref.timesteps.tolist()
    for t in ours.timesteps.tolist()[:-1]:  # diffusers adds ~1e-10·ε at the last step; we add none
        x0_pred, x_t = _inputs(t)
        a = ours.step(x0_pred, t, x_t, generator=torch.Generator().manual_seed(t))
        b = ref.step(x0_pred, t, x_t, generator=torch.Generator().manual_seed(t))
        torch.testing.assert_close(a.prev_sample, b.prev_sample, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("spacing", ["leading", "trailing"])
@pytest.mark.parametrize("n", [10, 50])
def test_ddim_full_loop_equals_diffusers(spacing, n):
    from diffusers import DDIMScheduler

    ref = DDIMScheduler(num_train_timesteps=300, trained_betas=SCH.betas.numpy(), prediction_type="sample",
                        clip_sample=False, set_alpha_to_one=True, timestep_spacing=spacing)
    ref.set_timesteps(n)
    ours = DDIMSampler(SCH, num_inference_steps=n, spacing=spacing)
    assert ours.timesteps.tolist() == ref.timesteps.tolist()

    def model_fn(x, t):
        return 0.8 * torch.sin(x) + 1e-3 * t.view(-1, 1, 1)

    x_T, _ = _inputs(0)
    x = x_T.clone()
    for t in ref.timesteps.tolist():
        x = ref.step(model_fn(x, torch.full((3,), t)), t, x, eta=0.0).prev_sample
    torch.testing.assert_close(sample_loop(model_fn, ours, x_T.shape, x_T=x_T), x, rtol=1e-4, atol=1e-4)


def test_ddim_with_eta_equals_diffusers_step():
    from diffusers import DDIMScheduler

    ref = DDIMScheduler(num_train_timesteps=300, trained_betas=SCH.betas.numpy(), prediction_type="sample",
                        clip_sample=False, timestep_spacing="trailing")
    ref.set_timesteps(30)
    ours = DDIMSampler(SCH, num_inference_steps=30, eta=0.7)
    for t in (299, 149, 9):
        x0_pred, x_t = _inputs(t)
        noise = torch.randn(x_t.shape, generator=torch.Generator().manual_seed(t))
        a = ours.step(x0_pred, t, x_t, noise=noise)
        b = ref.step(x0_pred, t, x_t, eta=0.7, variance_noise=noise)
        torch.testing.assert_close(a.prev_sample, b.prev_sample, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name, kwargs, stochastic", CONFIGS, ids=IDS)
def test_full_loop_converges_to_a_fixed_target(name, kwargs, stochastic):
    target = torch.linspace(-2, 2, 3 * 5 * 4).reshape(3, 5, 4)
    sampler = make_sampler(name, SCH, **kwargs)
    assert sampler.timesteps[0] >= sampler.timesteps[-1] and len(sampler.timesteps) == sampler.num_inference_steps
    x = sample_loop(lambda x_t, t: target, sampler, target.shape, torch.Generator().manual_seed(0))
    assert (x - target).abs().max() < 1e-5


@pytest.mark.parametrize("name, kwargs, stochastic", CONFIGS, ids=IDS)
def test_seeds_decide_the_output(name, kwargs, stochastic):
    sampler = make_sampler(name, SCH, **kwargs)

    def model_fn(x, t):
        return 0.5 * torch.tanh(x)

    def run(seed, x_T=None):
        return sample_loop(model_fn, sampler, (2, 8, 3), torch.Generator().manual_seed(seed), x_T=x_T)

    assert torch.equal(run(1), run(1))
    assert not torch.allclose(run(1), run(2))
    # with x_T fixed, only the stochastic samplers still depend on the seed
    x_T, _ = _inputs(4, (2, 8, 3))
    assert torch.allclose(run(1, x_T), run(2, x_T)) is not stochastic


@pytest.mark.parametrize("name, kwargs, tol", [
    ("ddpm", {}, 0.05),
    ("ddim", {"num_inference_steps": 300}, 0.02),
    ("dpmsolver", {"num_inference_steps": 50}, 0.03),
])
@pytest.mark.parametrize("var", [0.25, 1.0])
def test_samples_a_gaussian_with_the_exact_denoiser(name, kwargs, tol, var):
    # data x0 ~ N(0, var): E[x0 | x_t] = √ᾱ var / (ᾱ var + 1 − ᾱ) · x_t, so a correct sampler returns std √var
    def model_fn(x, t):
        ab = float(SCH.alpha_bar[t[0]])  # every sample is at the same step
        return ab**0.5 * var / (ab * var + 1 - ab) * x

    x = sample_loop(model_fn, make_sampler(name, SCH, **kwargs), (20000, 1), torch.Generator().manual_seed(0))
    assert float(x.std()) == pytest.approx(var**0.5, rel=tol)
    assert abs(float(x.mean())) < 0.03


def test_ddim_seeded_regression():
    def model_fn(x, t):
        return 0.5 * torch.tanh(x) + 0.001 * t.view(-1, 1, 1).float()

    x = sample_loop(model_fn, DDIMSampler(SCH, num_inference_steps=10), (2, 4, 3), torch.Generator().manual_seed(1234))
    assert float(x.sum()) == pytest.approx(0.9853374361991882, abs=1e-5)
    assert float(x[0, 0, 0]) == pytest.approx(0.05301849544048309, abs=1e-6)
    assert float(x.abs().mean()) == pytest.approx(0.20432178676128387, abs=1e-6)


def test_paper_sampler_updates():
    x0_pred, x_t = _inputs(2)
    noise = torch.randn(x_t.shape, generator=torch.Generator().manual_seed(8))
    paper = PaperSampler(SCH)
    var = float(SCH.posterior_variance[120])
    torch.testing.assert_close(paper.step(x0_pred, 120, x_t, noise=noise).prev_sample, x0_pred + var**0.5 * noise)
    renoise = PaperSampler(SCH, renoise=True)
    ab = float(SCH.alpha_bar[119])
    torch.testing.assert_close(renoise.step(x0_pred, 120, x_t, noise=noise).prev_sample,
                               ab**0.5 * x0_pred + (1 - ab) ** 0.5 * noise)
    for s in (paper, renoise):  # no noise at the last step
        assert torch.equal(s.step(x0_pred, 0, x_t, noise=noise).prev_sample, x0_pred)


def test_timestep_spacings():
    for n in (1, 7, 13, 300):
        trailing = make_timesteps(300, n, "trailing").tolist()
        leading = make_timesteps(300, n, "leading").tolist()
        assert len(trailing) == len(leading) == n
        assert trailing[0] == 299 and leading[-1] == 0
        assert trailing == sorted(set(trailing), reverse=True) and leading == sorted(set(leading), reverse=True)
    assert make_timesteps(300, 3, "trailing").tolist() == [299, 199, 99]
    assert make_timesteps(300, 3, "leading").tolist() == [200, 100, 0]
    assert DDIMSampler(SCH, num_inference_steps=7).prev_timestep(int(make_timesteps(300, 7, "trailing")[-1])) == -1


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # diffusers 0.43 under NumPy 2
def test_dpmsolver_timesteps_and_state():
    from diffusers import DPMSolverMultistepScheduler

    sampler = DPMSolverSampler(SCH, num_inference_steps=8)
    assert sampler.timesteps[0] == 299 and len(sampler.timesteps) == 8
    x0_pred, x_t = _inputs(1)
    with pytest.raises(ValueError, match="stateful"):
        sampler.step(x0_pred, int(sampler.timesteps[1]), x_t)
    # one step is diffusers' first-order DPM-Solver++ update on our betas
    ref = DPMSolverMultistepScheduler(num_train_timesteps=300, trained_betas=SCH.betas.numpy(),
                                      prediction_type="sample", timestep_spacing="trailing")
    ref.set_timesteps(8)
    a = sampler.step(x0_pred, 299, x_t)
    torch.testing.assert_close(a.prev_sample, ref.step(x0_pred, 299, x_t).prev_sample)
    # every schedule works, sigmoid included (diffusers' solver alone does not know it)
    sig = make_schedule(DiffusionConfig(beta_schedule="sigmoid"))
    target = torch.ones(2, 3)
    x = sample_loop(lambda x, t: target, DPMSolverSampler(sig, 5), (2, 3), torch.Generator().manual_seed(0))
    assert (x - target).abs().max() < 1e-5


def test_impute_and_callback_hooks():
    sampler = DDIMSampler(SCH, num_inference_steps=5)
    seen, calls = [], []

    def impute(x, t):
        x = x.clone()
        x[:, 0] = 7.0  # overwrite "key pose" 0
        return x

    def model_fn(x, t):
        seen.append((x[:, 0].clone(), t.clone()))
        return torch.zeros_like(x)

    out = sample_loop(model_fn, sampler, (2, 4, 3), torch.Generator().manual_seed(0), impute=impute,
                      callback=lambda i, t, o: calls.append((i, t, isinstance(o, StepOutput))))
    assert len(seen) == 5 and all(bool((x == 7.0).all()) for x, _ in seen)
    assert [t.tolist() for _, t in seen] == [[t, t] for t in sampler.timesteps.tolist()]
    assert calls == [(i, t, True) for i, t in enumerate(sampler.timesteps.tolist())]
    assert out.shape == (2, 4, 3) and torch.equal(out, torch.zeros_like(out))  # not imputed after the last step


def test_bad_arguments_raise_config_error():
    with pytest.raises(ConfigError, match="ddpm, paper, ddim, dpmsolver"):
        make_sampler("euler", SCH)
    with pytest.raises(ConfigError, match="num_inference_steps"):
        make_sampler("ddim", SCH, num_inference_steps=301)
    with pytest.raises(ConfigError, match="num_inference_steps"):
        DPMSolverSampler(SCH).set_timesteps(0)
    with pytest.raises(ConfigError, match="spacing"):
        make_sampler("ddim", SCH, spacing="linspace")
    with pytest.raises(ConfigError, match="eta"):
        make_sampler("ddim", SCH, eta=-1.0)
    with pytest.raises(ConfigError, match="paper"):
        make_sampler("paper", SCH, eta=0.5)
    with pytest.raises(ValueError, match="not in this sampler"):
        DDIMSampler(SCH, num_inference_steps=10).step(*_inputs(0)[:1], 298, _inputs(0)[1])

"""Guided sampling: guidance lowers the obstacle cost, warm start, candidate scoring."""

import numpy as np
import pytest
import torch

from trustnav_planner.costs import CostConfig, EgoFrame, EsdfGrid
from trustnav_planner.model import ConditionalUnet1D
from trustnav_planner.representation import Normalizer
from trustnav_planner.sampler import (
    Conditioning,
    CostInputs,
    GuidedSampler,
    NoiseScheduleConfig,
    SamplerConfig,
)

from .helpers import tiny_denoiser_config

H = 16


def _straight_line(h: int = H, length: float = 4.0) -> torch.Tensor:
    """The prior the oracle denoiser believes in: straight ahead along ego x, 0 -> length m."""
    s = torch.linspace(0.0, length, h)
    return torch.stack([s, torch.zeros(h), torch.zeros(h)], dim=-1)


class OracleDenoiser:
    """Predicts the noise that makes x0_hat the straight line: a stand-in for a trained model that
    learned to fly straight, so the test isolates what guidance does."""

    def __init__(self, normalizer: Normalizer, schedule: NoiseScheduleConfig) -> None:
        self.x0 = normalizer.encode(_straight_line())
        self.abar = schedule.ddim().alphas_cumprod

    def __call__(self, x, t, v0, goal, context):
        abar = self.abar[int(t[0])]
        return (x - abar.sqrt() * self.x0) / (1 - abar).sqrt()


def _wall_grid() -> EsdfGrid:
    """A wall 0.4 m thick across world x in [1.8, 2.2] m, spanning y and z: distance = |x - 2| - 0.2."""
    res = 0.1
    shape = (60, 40, 20)
    x = np.arange(shape[0]) * res - 1.0
    dist = np.abs(x - 2.0) - 0.2
    field = np.broadcast_to(dist[:, None, None], shape).astype(np.float32)
    return EsdfGrid(field, (-1.0, -2.0, -1.0), res)


def _sampler(representation: str, guidance: bool, **kw) -> GuidedSampler:
    cfg = tiny_denoiser_config(horizon=H, use_image=False, use_reliability=False)
    model = ConditionalUnet1D(cfg)
    lines = torch.stack([_straight_line(length=v) for v in (2.0, 6.0)]).numpy()
    lines[0, :, 1:] = -1.0
    lines[1, :, 1:] = 1.0
    normalizer = Normalizer.fit(lines, representation)
    schedule = NoiseScheduleConfig(num_train_timesteps=50)
    sc = SamplerConfig(
        num_candidates=6,
        steps=8,
        guidance=guidance,
        guidance_scale=0.5,
        costs=CostConfig(w_goal=0.0),
        **kw,
    )
    sampler = GuidedSampler(model, normalizer, schedule, sc)
    sampler.denoise = OracleDenoiser(normalizer, schedule)
    return sampler


@pytest.mark.parametrize("representation", ["ego", "delta"])
def test_guidance_lowers_obstacle_cost_through_a_wall(representation: str) -> None:
    cond = Conditioning(v0=torch.zeros(3), goal=torch.tensor([4.0, 0.0, 0.0]))
    inputs = CostInputs(frame=EgoFrame((0.0, 0.0, 0.0), 0.0), hard=_wall_grid())
    results = {}
    for guidance in (False, True):
        sampler = _sampler(representation, guidance)
        results[guidance] = sampler.sample(cond, inputs, generator=torch.Generator().manual_seed(0))
    plain, guided = results[False], results[True]
    assert plain.candidates.shape == (6, H, 3)
    assert float(plain.costs.obs.mean()) > 1.0  # the straight line goes through the wall
    # The wall spans y and z: only pulling the line back lowers the cost. A delta step moves the
    # whole tail of the line, so its cap on the waypoints' displacement binds harder than ego's.
    ratio = {"ego": 0.6, "delta": 0.85}[representation]
    assert float(guided.costs.obs.mean()) < ratio * float(plain.costs.obs.mean())
    assert guided.best == int(torch.argmin(guided.costs.total))


def test_warm_start_uses_fewer_later_steps_and_stays_near_previous_plan() -> None:
    sampler = _sampler("ego", guidance=False, warm_start_strength=0.5, fast_steps=3)
    cold = sampler.timesteps(fast=False, warm=False)
    warm = sampler.timesteps(fast=True, warm=True)
    assert len(cold) == 8 and len(warm) == 3
    assert cold[0] == 49 and warm[0] < 30  # warm start begins mid-schedule
    cond = Conditioning(v0=torch.zeros(3), goal=torch.tensor([4.0, 0.0, 0.0]))
    inputs = CostInputs(frame=EgoFrame((0.0, 0.0, 0.0), 0.0))
    previous = _straight_line()
    result = sampler.sample(
        cond, inputs, fast=True, warm_start=previous, generator=torch.Generator().manual_seed(1)
    )
    assert result.warm_started and result.steps == 3
    assert torch.allclose(result.candidates, previous.expand(6, -1, -1), atol=1e-3)
    with pytest.raises(ValueError, match="warm_start"):
        sampler.sample(cond, inputs, warm_start=torch.zeros(5, 3))


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="warm_start_strength"):
        SamplerConfig(warm_start_strength=0.0)
    with pytest.raises(ValueError, match="anisotropy"):
        SamplerConfig(anisotropy=(1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match="beta_schedule"):
        NoiseScheduleConfig(beta_schedule="cosine")


@pytest.mark.parametrize("representation", ["ego", "delta"])
def test_one_guidance_step_moves_no_waypoint_further_than_the_cap(representation: str) -> None:
    sampler = _sampler(representation, guidance=True, max_guidance_step_m=0.3)
    sampler.config.costs = CostConfig(w_goal=4.0)
    line = _straight_line()
    x0_hat = sampler.normalizer.encode(line)[None]
    far_goal = torch.tensor([4.0, 3.0, 0.0])  # 3 m to the side of where the line ends
    step = sampler._guidance_step(x0_hat, far_goal, CostInputs(frame=EgoFrame((0, 0, 0), 0.0)))
    moved = sampler.normalizer.decode(x0_hat - step) - sampler.normalizer.decode(x0_hat)
    assert float(moved.norm(dim=-1).max()) == pytest.approx(0.3, abs=1e-4)
    # towards the goal: the end point's lateral offset shrinks, it does not overshoot
    end = sampler.normalizer.decode(x0_hat - step)[0, -1]
    assert 0.0 < float(end[1]) <= 0.3 + 1e-4


@pytest.mark.parametrize("backend", ["onnx", "trace"])
@pytest.mark.parametrize("context", [(True, True), (True, False), (False, False)])
def test_every_backend_predicts_the_eager_network(backend: str, context: tuple) -> None:
    use_image, use_reliability = context
    cfg = tiny_denoiser_config(horizon=H, use_image=use_image, use_reliability=use_reliability)
    torch.manual_seed(0)
    model = ConditionalUnet1D(cfg).eval()
    lines = torch.stack([_straight_line(), _straight_line(length=2.0)]).numpy()
    normalizer = Normalizer.fit(lines, "ego")
    schedule = NoiseScheduleConfig(num_train_timesteps=50)
    sampler = GuidedSampler(model, normalizer, schedule, SamplerConfig(backend=backend))
    with torch.no_grad():
        ctx = model.encode_context(
            torch.randn(1, cfg.n_image_tokens, cfg.image_token_dim) if use_image else None,
            torch.randn(1, cfg.n_reliability_tokens, cfg.reliability_token_dim)
            if use_reliability
            else None,
        )
        x, v0, goal = torch.randn(5, H, 3), torch.randn(1, 3), torch.randn(1, 3)
        for t in (3, 40):  # one export per shape serves every timestep
            t_tensor = torch.tensor([t])
            expected = model(x, t_tensor, v0, goal, ctx)
            got = sampler._network(x, t_tensor, v0, goal, ctx)
            torch.testing.assert_close(got, expected, atol=1e-4, rtol=1e-4)
    assert sampler.backend == backend and len(sampler._compiled) == 1

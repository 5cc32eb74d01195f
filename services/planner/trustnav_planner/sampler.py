"""Guided DDIM sampling of K candidate trajectories, exactly as the paper's Guidance section, with an
optional warm start from the previous plan for fast replanning.

Ego-path: project x_t to x0_hat, step x0_hat against the metric cost gradient (scaled by the
anisotropy A), derive eps_hat DDIM-style and take the reverse step with it. Delta-path: positions
by cumulative sum, the position gradient mapped back through the cumsum's transpose and applied to
the denoised state x_{t-1}.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import io
import logging
import math
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field

import torch
from diffusers import DDIMScheduler, DDPMScheduler

from trustnav_planner.costs import CostConfig, CostTerms, EgoFrame, EsdfGrid, trajectory_costs
from trustnav_planner.model import ConditionalUnet1D, ObservationContext
from trustnav_planner.representation import Normalizer, positions_grad_to_state_grad

logger = logging.getLogger(__name__)

BETA_SCHEDULES = ("linear", "scaled_linear", "squaredcos_cap_v2")
BACKENDS = ("onnx", "trace", "eager")


@dataclass
class NoiseScheduleConfig:
    """The DDPM forward process shared by training and sampling (stored in the checkpoint)."""

    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"

    def __post_init__(self) -> None:
        if self.num_train_timesteps < 2:
            raise ValueError(f"num_train_timesteps must be >= 2, got {self.num_train_timesteps}")
        if self.beta_schedule not in BETA_SCHEDULES:
            raise ValueError(
                f"beta_schedule must be one of {BETA_SCHEDULES}, got {self.beta_schedule!r}"
            )

    def ddpm(self) -> DDPMScheduler:
        # clip_sample off: guidance may legitimately push x0 outside the training range.
        return DDPMScheduler(
            num_train_timesteps=self.num_train_timesteps,
            beta_schedule=self.beta_schedule,
            clip_sample=False,
            prediction_type="epsilon",
        )

    def ddim(self, clip_sample_range: float | None = None) -> DDIMScheduler:
        """clip_sample_range: bound on the predicted x0 in normalised units (None: unbounded)."""
        # "trailing" spacing starts few-step sampling at t = T-1 (pure noise), not at T - T/steps.
        return DDIMScheduler(
            num_train_timesteps=self.num_train_timesteps,
            beta_schedule=self.beta_schedule,
            clip_sample=clip_sample_range is not None,
            clip_sample_range=1.0 if clip_sample_range is None else clip_sample_range,
            prediction_type="epsilon",
            timestep_spacing="trailing",
            set_alpha_to_one=True,
        )


@dataclass
class SamplerConfig:
    """How candidates are drawn and steered."""

    num_candidates: int = 16  # K
    # DDIM steps of a plan from noise (the "default" setting). On the val split (150 samples,
    # shipped defaults otherwise) 8 / 7 / 6 steps scored goal 0.59 / 0.58 / 0.62 m, violation
    # 1.0 / 1.0 / 0.8 % and 3 / 3 / 9 unflyable plans; 7 keeps a cold plan under 50 ms here.
    steps: int = 7
    fast_steps: int = 4  # DDIM steps of a fast plan
    warm_start_strength: float = 0.5  # share of the noise schedule a warm start is re-noised to
    eta: float = 0.0  # DDIM stochasticity (1.0 ~ the paper's DDPM reverse step)
    guidance: bool = True
    guidance_scale: float = 0.3  # s
    anisotropy: tuple[float, float, float] = (1.0, 1.0, 0.5)  # A = [a_x, a_y, a_z]
    max_guidance_step_m: float = 0.3  # per-waypoint cap of one guidance step [m], keeps s stable
    # Bound on x0_hat in normalised units. Wider than the training range [-1, 1] so guidance can
    # leave it, bounded so that a poor epsilon at high noise (x0_hat = (x_t - ...) / sqrt(abar_t),
    # abar_t ~ 0) cannot fling waypoints hundreds of metres away.
    clip_sample_range: float = 1.5
    # "onnx": the denoiser is exported to ONNX once per batch shape (~1-2 s) and run by ONNX
    # Runtime on the CPU, about half the time of a traced forward at K=16 here; it falls back to
    # "trace" (with a warning) where onnxruntime is not installed. "trace": torch.jit.trace, which
    # in turn halved eager's time, whose per-module Python overhead dominates at these sizes.
    # "eager": plain module calls (any device, and what the tests' analytic denoisers need).
    backend: str = "onnx"
    costs: CostConfig = field(default_factory=CostConfig)

    def __post_init__(self) -> None:
        if isinstance(self.costs, dict):
            self.costs = CostConfig(**self.costs)
        self.anisotropy = tuple(float(a) for a in self.anisotropy)
        if self.num_candidates < 1:
            raise ValueError(f"num_candidates must be >= 1, got {self.num_candidates}")
        if self.steps < 1 or self.fast_steps < 1:
            raise ValueError(
                f"steps and fast_steps must be >= 1, got {self.steps}, {self.fast_steps}"
            )
        if not 0.0 < self.warm_start_strength <= 1.0:
            raise ValueError(
                f"warm_start_strength must be in (0, 1], got {self.warm_start_strength}"
            )
        if not 0.0 <= self.eta <= 1.0:
            raise ValueError(f"eta must be in [0, 1], got {self.eta}")
        if not (math.isfinite(self.guidance_scale) and self.guidance_scale >= 0):
            raise ValueError(f"guidance_scale must be finite and >= 0, got {self.guidance_scale}")
        if len(self.anisotropy) != 3 or any(not math.isfinite(a) or a < 0 for a in self.anisotropy):
            raise ValueError(f"anisotropy must be three finite values >= 0, got {self.anisotropy}")
        if not (math.isfinite(self.clip_sample_range) and self.clip_sample_range >= 1.0):
            raise ValueError(
                f"clip_sample_range must be finite and >= 1, got {self.clip_sample_range}"
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if not self.max_guidance_step_m > 0:
            raise ValueError(f"max_guidance_step_m must be > 0, got {self.max_guidance_step_m}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Conditioning:
    """One observation, shared by all K candidates. v0, goal: (3,) ego frame [m/s], [m];
    image_tokens (N_I, C_I), reliability_tokens (N_S, C_S) or None when the model does not use them."""

    v0: torch.Tensor
    goal: torch.Tensor
    image_tokens: torch.Tensor | None = None
    reliability_tokens: torch.Tensor | None = None


@dataclass
class CostInputs:
    """What the costs need: the vehicle's ego frame in the world and the ESDF layers (None: absent)."""

    frame: EgoFrame
    hard: EsdfGrid | None = None
    soft: EsdfGrid | None = None


@dataclass
class SampleResult:
    """candidates (K, H, 3) ego-frame waypoints [m]; costs per candidate; best = argmin total."""

    candidates: torch.Tensor
    costs: CostTerms
    best: int
    steps: int
    warm_started: bool
    timesteps: list[int]
    elapsed_ms: float


class GuidedSampler:
    """Draws K candidates from the denoiser, steered by the costs, and scores them.

    Holds its own DDIM scheduler (stateful in diffusers), so use one sampler per thread."""

    def __init__(
        self,
        model: ConditionalUnet1D,
        normalizer: Normalizer,
        schedule: NoiseScheduleConfig,
        config: SamplerConfig,
    ) -> None:
        self.model = model.eval()
        # callable (x, t, v0, goal, context) -> eps; tests swap in an analytic denoiser
        self.denoise = self._network
        # the traced or exported denoiser per input shapes (see _network)
        self._compiled: dict[tuple, Callable[..., torch.Tensor]] = {}
        self.normalizer = normalizer
        self.config = config
        self.scheduler = schedule.ddim(config.clip_sample_range)
        self.num_train_timesteps = schedule.num_train_timesteps
        self._alphas_cumprod = self.scheduler.alphas_cumprod.to(torch.float32)
        # metric step [m] -> normalised step, per channel
        self._to_normalized = torch.tensor(normalizer.scale, dtype=torch.float32)
        self._anisotropy = torch.tensor(config.anisotropy, dtype=torch.float32)

    def _network(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        v0: torch.Tensor,
        goal: torch.Tensor,
        context: ObservationContext,
    ) -> torch.Tensor:
        backend = self.backend
        if backend == "eager":
            return self.model(x, t, v0, goal, context)
        kv = [p for pair in (context.image, context.reliability) if pair is not None for p in pair]
        key = (
            tuple(x.shape),
            tuple(v0.shape),
            context.image is not None,
            context.reliability is not None,
            tuple(tuple(p.shape) for p in kv),
        )
        compiled = self._compiled.get(key)
        if compiled is None:
            wrapper = _FlatContext(
                self.model, context.image is not None, context.reliability is not None
            )
            start = time.perf_counter()
            inputs = (x, t, v0, goal, *kv)
            compiled = (
                _export_onnx(wrapper, inputs) if backend == "onnx" else _trace(wrapper, inputs)
            )
            logger.info(
                "%s the denoiser for batch %s in %.1f s",
                "exported (ONNX)" if backend == "onnx" else "traced",
                tuple(x.shape),
                time.perf_counter() - start,
            )
            self._compiled[key] = compiled
        return compiled(x, t, v0, goal, *kv)

    @property
    def backend(self) -> str:
        """The backend that runs the denoiser: config.backend, or "trace" for "onnx" where
        onnxruntime is missing."""
        if self.config.backend == "onnx" and not _onnxruntime_available():
            return "trace"
        return self.config.backend

    def timesteps(self, fast: bool, warm: bool) -> list[int]:
        """The DDIM timesteps of a plan. A warm start keeps the last ``fast_steps`` of a schedule
        stretched by 1/strength, i.e. it starts from an intermediate noise level (like img2img)."""
        cfg = self.config
        steps = cfg.fast_steps if fast else cfg.steps
        if warm:
            total = min(
                self.num_train_timesteps, max(steps, round(steps / cfg.warm_start_strength))
            )
            self.scheduler.set_timesteps(total)
            return [int(t) for t in self.scheduler.timesteps[-steps:]]
        self.scheduler.set_timesteps(min(steps, self.num_train_timesteps))
        return [int(t) for t in self.scheduler.timesteps]

    @torch.no_grad()
    def sample(
        self,
        cond: Conditioning,
        cost_inputs: CostInputs,
        fast: bool = False,
        warm_start: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> SampleResult:
        """warm_start: (H, 3) ego-frame waypoints [m] of the previous plan, already shifted to now."""
        start = time.perf_counter()
        cfg = self.config
        h = self.model.config.horizon
        k = cfg.num_candidates
        goal = cond.goal.to(torch.float32)
        v0 = cond.v0.to(torch.float32)
        context = self.model.encode_context(
            None if cond.image_tokens is None else cond.image_tokens.to(torch.float32)[None],
            None
            if cond.reliability_tokens is None
            else cond.reliability_tokens.to(torch.float32)[None],
        )
        timesteps = self.timesteps(fast, warm_start is not None)
        noise = torch.randn((k, h, 3), generator=generator)
        if warm_start is not None:
            if tuple(warm_start.shape) != (h, 3):
                raise ValueError(
                    f"warm_start must be ({h}, 3) ego waypoints, got {tuple(warm_start.shape)}"
                )
            x0_prev = self.normalizer.encode(warm_start.to(torch.float32))[None].expand(k, -1, -1)
            x = self.scheduler.add_noise(x0_prev, noise, torch.tensor([timesteps[0]]))
        else:
            x = noise
        v0_b, goal_b = v0[None], goal[None]
        for t in timesteps:
            x = self._step(x, t, v0_b, goal_b, context, goal, cost_inputs, generator)
        positions = self.normalizer.decode(x)
        terms = trajectory_costs(
            positions, goal, cost_inputs.frame, cfg.costs, cost_inputs.hard, cost_inputs.soft
        )
        best = int(torch.argmin(terms.total))
        return SampleResult(
            candidates=positions,
            costs=terms,
            best=best,
            steps=len(timesteps),
            warm_started=warm_start is not None,
            timesteps=timesteps,
            elapsed_ms=(time.perf_counter() - start) * 1e3,
        )

    def _step(
        self,
        x: torch.Tensor,
        t: int,
        v0: torch.Tensor,
        goal_b: torch.Tensor,
        context: ObservationContext,
        goal: torch.Tensor,
        cost_inputs: CostInputs,
        generator: torch.Generator | None,
    ) -> torch.Tensor:
        cfg = self.config
        t_tensor = torch.tensor([t], dtype=torch.long)
        eps = self.denoise(x, t_tensor, v0, goal_b, context)
        if not cfg.guidance or cfg.guidance_scale == 0:
            return self.scheduler.step(eps, t, x, eta=cfg.eta, generator=generator).prev_sample
        abar = self._alphas_cumprod[t]
        x0_hat = (x - (1 - abar).sqrt() * eps) / abar.sqrt()
        x0_hat = x0_hat.clamp(-cfg.clip_sample_range, cfg.clip_sample_range)
        step_norm = self._guidance_step(x0_hat, goal, cost_inputs)
        if self.normalizer.representation == "ego":
            x0_star = x0_hat - step_norm
            eps_hat = (x - abar.sqrt() * x0_star) / (1 - abar).sqrt()
            return self.scheduler.step(eps_hat, t, x, eta=cfg.eta, generator=generator).prev_sample
        prev = self.scheduler.step(eps, t, x, eta=cfg.eta, generator=generator).prev_sample
        return prev - step_norm

    def _guidance_step(
        self, x0_hat: torch.Tensor, goal: torch.Tensor, cost_inputs: CostInputs
    ) -> torch.Tensor:
        """The normalised-state displacement s * A * dC/d(state) evaluated at the clean estimate
        x0_hat (K, H, 3), with the metric step capped per waypoint at max_guidance_step_m."""
        cfg = self.config
        with torch.enable_grad():
            positions = self.normalizer.decode(x0_hat).detach().requires_grad_(True)
            terms = trajectory_costs(
                positions, goal, cost_inputs.frame, cfg.costs, cost_inputs.hard, cost_inputs.soft
            )
            (grad,) = torch.autograd.grad(terms.total.sum(), positions)
        representation = self.normalizer.representation
        grad = positions_grad_to_state_grad(grad, representation)
        step_m = cfg.guidance_scale * self._anisotropy * grad
        if representation == "ego":
            norm = step_m.norm(dim=-1, keepdim=True)
        else:
            # A delta step moves every later waypoint: through the cumsum the last one moves by the
            # sum of all H steps, so the cap applies to the waypoints' displacement (per candidate),
            # else a goal gradient that reaches every delta flings the end point H times too far.
            norm = torch.cumsum(step_m, dim=-2).norm(dim=-1).amax(dim=-1)[..., None, None]
        step_m = step_m * torch.clamp(cfg.max_guidance_step_m / norm.clamp_min(1e-12), max=1.0)
        return step_m * self._to_normalized


@contextlib.contextmanager
def _quiet_tracing() -> Iterator[None]:
    """Silence what tracing the denoiser (for torch.jit.trace or torch.onnx.export) warns of."""
    with warnings.catch_warnings():
        # The shape branches it warns about are fixed per cache key by construction.
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        # Deprecated in favour of torch.compile, which took ~150 s to warm up here.
        warnings.simplefilter("ignore", DeprecationWarning)
        yield


def _trace(
    wrapper: torch.nn.Module, inputs: tuple[torch.Tensor, ...]
) -> Callable[..., torch.Tensor]:
    with _quiet_tracing():
        return torch.jit.trace(wrapper, inputs, check_trace=False)


@functools.cache
def _onnxruntime_available() -> bool:
    if importlib.util.find_spec("onnxruntime") is None:
        logger.warning("onnxruntime is not installed: the denoiser runs traced (slower on CPU)")
        return False
    return True


def _export_onnx(
    wrapper: torch.nn.Module, inputs: tuple[torch.Tensor, ...]
) -> Callable[..., torch.Tensor]:
    """The denoiser exported for these input shapes and run by ONNX Runtime on the CPU with as
    many threads as torch uses: a callable with the traced denoiser's signature."""
    import onnxruntime as ort

    names = [f"input_{i}" for i in range(len(inputs))]
    buffer = io.BytesIO()
    with _quiet_tracing():
        torch.onnx.export(
            wrapper,
            inputs,
            buffer,
            input_names=names,
            output_names=["eps"],
            opset_version=18,
            dynamo=False,
        )
    options = ort.SessionOptions()
    options.intra_op_num_threads = torch.get_num_threads()
    options.inter_op_num_threads = 1
    options.log_severity_level = 3  # warnings about unused initialisers are noise here
    session = ort.InferenceSession(buffer.getvalue(), options, providers=["CPUExecutionProvider"])
    # Inputs the graph folded away (none today) are not fed.
    wanted = {i.name for i in session.get_inputs()}

    def run(*tensors: torch.Tensor) -> torch.Tensor:
        feed = {
            name: tensor.detach().cpu().contiguous().numpy()
            for name, tensor in zip(names, tensors, strict=True)
            if name in wanted
        }
        return torch.from_numpy(session.run(None, feed)[0])

    return run


class _FlatContext(torch.nn.Module):
    """The denoiser with its observation context as flat tensors, which torch.jit.trace needs."""

    def __init__(self, model: ConditionalUnet1D, has_image: bool, has_reliability: bool) -> None:
        super().__init__()
        self.model = model
        self.has_image = has_image
        self.has_reliability = has_reliability

    def forward(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        v0: torch.Tensor,
        goal: torch.Tensor,
        *kv: torch.Tensor,
    ) -> torch.Tensor:
        kv_list = list(kv)
        image = (kv_list.pop(0), kv_list.pop(0)) if self.has_image else None
        reliability = (kv_list.pop(0), kv_list.pop(0)) if self.has_reliability else None
        return self.model(x, t, v0, goal, ObservationContext(image=image, reliability=reliability))

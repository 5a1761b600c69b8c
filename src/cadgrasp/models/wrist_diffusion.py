"""Wrist-pose diffusion conditioned on a seed point's scene feature, and the joint head (paper section 3.2;
official details in ``shared/reference/official-implementation.md`` section 3, DexGraspNet 2.0's part).

A wrist pose (R_camera_ibs, t_camera_wrist) at a seed point p (all in the camera' frame) is the 12-vector

    x = [vec(R) (9, row-major, the raw matrix), s_t (t - vc(p))],   s_t = 25, vc = centre of p's 5 mm voxel,

diffused by a 1000-step linear-beta DDPM (``ddpm``) with v-prediction. The denoiser is the official MLP:
concat(x_t, f + PE(t)) -> 512 -> Mish -> 256 -> Mish -> 12 (Xavier-normal init), f the seed's scene feature
(B, C) and PE a C-d sinusoidal embedding of t / T with frequencies scaled by an extra 10,000. The joint head is
nflows' ResidualNet (hidden 64, 2 blocks) on [f, vec(R), s_t (t - vc)], trained on the ground-truth pose.

Sampling (``wrist_samplers``): ``sample_ode`` is the official probability-flow ODE (200 Euler steps with the
exact log-likelihood; the fidelity reference), ``sample_fast`` the default (10-step DPM-Solver++(2M), log-sigma
spaced, with the same exact divergence integrated by the trapezoid rule). Both need tr(dv/dx_t); because the
network is two hidden layers, tr(W3 D2 W2 D1 W1x) = d2^T (W2 * (W1x W3)^T) d1 with D = diag(mish'(h)), an exact
closed form at the cost of about one extra layer (``trace="closed_form"``); ``trace="autograd"`` computes the
12 x 12 Jacobian's diagonal by 12 backward passes, as the official code (tests check they agree).
The first layer's feature part W1c f is the same at every step and is computed once per sample.

score = log p(x) + graspness_scale * graspness(seed) (official scale 5); CADGrasp keeps the top-5 per view.
"""

import math
from dataclasses import dataclass, field
from typing import Literal

import torch
import torch.nn.functional as F
from jaxtyping import Float, Int
from torch import Tensor, nn

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.models.ddpm import DDPMSchedule, DDPMScheduleConfig
from cadgrasp.models.pretrained import PretrainedModel
from cadgrasp.models.wrist_samplers import DDIMSpacing, project_to_so3, sample_ddim, sample_pf_ode

POSE_DIM = 12
"""Length of the diffused pose vector x: 9 rotation entries + 3 scaled translation."""

TraceMethod = Literal["closed_form", "autograd"]


@dataclass(frozen=True)
class WristDiffusionConfig:
    feature_dim: int = 128
    """C: length of the seed feature; must equal the scene network's ``feature_dim`` (official 512)."""
    hidden_dims: tuple[int, int] = (512, 256)
    """Widths of the denoiser's two hidden layers (official 512, 256)."""
    time_embed_scale: float = 10000.0
    """PE(t) = sinusoid of (t / T) * time_embed_scale (the official extra x10,000 on the frequencies)."""
    translation_scale: float = 25.0
    """s_t: x[9:] = s_t (t - vc(seed)) [1/m] (official 25)."""
    voxel_size_m: float = 0.005
    """Edge of the voxel whose centre vc(seed) is the translation's origin [m] (official 5 mm)."""
    num_joints: int = 16
    """J, joints the joint head predicts (LEAP: 16), in the hand spec's order."""
    joint_hidden: int = 64
    """Width of the joint head's residual blocks (official nflows ResidualNet 64)."""
    joint_blocks: int = 2
    """Residual blocks of the joint head (official 2)."""
    diffusion_weight: float = 10.0
    """Weight of the v-prediction MSE in the loss (official 10)."""
    joint_weight: float = 1.0
    """Weight of the joint SmoothL1 in the loss (official 1)."""
    schedule: DDPMScheduleConfig = field(default_factory=DDPMScheduleConfig)
    """The DDPM noise schedule (official: 1000 steps, linear beta 1e-4 .. 0.02)."""
    graspness_scale: float = 5.0
    """score = log p + graspness_scale * graspness(seed) (official 5)."""
    ode_steps: int = 200
    """Euler steps of the reference probability-flow ODE (official 200; a divisor of the schedule's steps)."""
    fast_steps: int = 10
    """Solver steps of the fast sampler."""
    fast_order: int = 2
    """1: DDIM; 2: DPM-Solver++(2M) (same cost; far closer to the ODE at 10 steps, see the tests)."""
    fast_spacing: DDIMSpacing = "log_sigma"
    """Step spacing of the fast sampler: ``log_sigma`` (even in log noise level) or ``trailing``."""
    top_k: int = 5
    """Candidates kept per view (CADGrasp: 5; DexGraspNet 2.0 baseline: 1)."""

    def __post_init__(self) -> None:
        own = "WristDiffusionConfig"
        for name in ("feature_dim", "num_joints", "joint_hidden", "joint_blocks", "ode_steps", "fast_steps", "top_k"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (0 if name == "joint_blocks" else 1):
                raise ConfigError(own, name, v, "must be a positive integer")
        if self.feature_dim % 2:
            raise ConfigError(own, "feature_dim", self.feature_dim, "must be even (sin/cos halves of PE)")
        hd = self.hidden_dims
        if len(hd) != 2 or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in hd):
            raise ConfigError(own, "hidden_dims", hd, "must be two positive integers (official (512, 256))")
        for name in ("time_embed_scale", "translation_scale", "voxel_size_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(own, name, getattr(self, name), "must be > 0")
        for name in ("diffusion_weight", "joint_weight", "graspness_scale"):
            if not getattr(self, name) >= 0:
                raise ConfigError(own, name, getattr(self, name), "must be >= 0")
        if self.schedule.num_train_steps % self.ode_steps:
            raise ConfigError(
                own, "ode_steps", self.ode_steps, f"must divide the schedule's {self.schedule.num_train_steps} steps"
            )
        if self.fast_steps > self.schedule.num_train_steps:
            raise ConfigError(own, "fast_steps", self.fast_steps, "must not exceed the schedule's steps")
        if self.fast_order not in (1, 2):
            raise ConfigError(own, "fast_order", self.fast_order, "must be 1 (DDIM) or 2 (DPM-Solver++ 2M)")
        if self.fast_spacing not in ("log_sigma", "trailing"):
            raise ConfigError(own, "fast_spacing", self.fast_spacing, "must be 'log_sigma' or 'trailing'")


@dataclass
class WristSamples:
    """One wrist sample per seed, camera' frame. B = number of seeds."""

    R_camera_ibs: Float[Tensor, "B 3 3"]
    """Rotation of the IBS (palm) frame, projected to SO(3) (det +1)."""
    t_camera_wrist: Float[Tensor, "B 3"]
    """Wrist translation [m]."""
    joints: Float[Tensor, "B J"]
    """Joint angles [rad] from the joint head (the one-stage baseline's; CADGrasp discards them)."""
    log_prob: Float[Tensor, " B"]
    """log p(x) of the 12-D pose vector [nats] under the sampler's ODE."""
    score: Float[Tensor, " B"]
    """log_prob + graspness_scale * graspness(seed) (log_prob alone when no graspness was given)."""
    x: Float[Tensor, "B 12"]
    """The raw sampled pose vector (before the SO(3) projection)."""

    def __len__(self) -> int:
        return int(self.score.shape[0])

    def select(self, index: Int[Tensor, " K"]) -> "WristSamples":
        """The samples at ``index`` (K,)."""
        return WristSamples(*(getattr(self, f)[index] for f in self.__dataclass_fields__))


def top_k_indices(score: Float[Tensor, "V S"], k: int) -> Int[Tensor, "V K"]:
    """Per view (row), the indices of the ``k`` highest scores, best first (K = min(k, S))."""
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise InputError(f"top_k_indices: k = {k!r}; pass a positive integer (CADGrasp uses 5)")
    return torch.topk(score, min(k, score.shape[-1]), dim=-1, sorted=True).indices


def voxel_centre(p: Float[Tensor, "B 3"], voxel_size_m: float) -> Float[Tensor, "B 3"]:
    """Centre of the ``voxel_size_m`` voxel (grid at the frame's origin) containing each point [m]."""
    return (torch.floor(p / voxel_size_m) + 0.5) * voxel_size_m


def _mish_and_grad(h: Tensor) -> tuple[Tensor, Tensor]:
    """mish(h) = h tanh(sp) and its derivative tanh(sp) + h sigmoid(h) (1 - tanh(sp)^2), sp = softplus(h), from
    one exp: tanh(log(1 + e)) = n / (n + 2) with n = e (e + 2), e = exp(h) (clamped at 20, where tanh(sp) and
    sigmoid are 1 in float32). F.mish takes three transcendentals per element and is the sampler's largest
    cost on CPU; in place where possible, as every large temporary costs page faults on a loaded machine."""
    e = h.clamp(max=20.0).exp_()
    tsp = (e + 2).mul_(e)
    tsp = tsp.div_(tsp + 2)
    sig = e.div_(e + 1)
    return h * tsp, (tsp * tsp).neg_().add_(1).mul_(sig).mul_(h).add_(tsp)


class ResidualNet(nn.Module):
    """nflows' ResidualNet (no batch norm, no dropout, ReLU): in -> H, blocks of
    (ReLU, Linear, ReLU, Linear) + skip, -> out; each block's last layer starts near zero (U(-1e-3, 1e-3))."""

    def __init__(self, in_features: int, out_features: int, hidden: int, blocks: int) -> None:
        super().__init__()
        self.initial = nn.Linear(in_features, hidden)
        self.blocks = nn.ModuleList(
            nn.ModuleList([nn.Linear(hidden, hidden), nn.Linear(hidden, hidden)]) for _ in range(blocks)
        )
        for _, last in self.blocks:
            nn.init.uniform_(last.weight, -1e-3, 1e-3)
            nn.init.uniform_(last.bias, -1e-3, 1e-3)
        self.final = nn.Linear(hidden, out_features)

    def forward(self, x: Tensor) -> Tensor:
        h = self.initial(x)
        for first, last in self.blocks:
            h = h + last(F.relu(first(F.relu(h))))
        return self.final(h)


class _BoundDenoiser:
    """The denoiser with its per-sample feature term precomputed: a ``wrist_samplers.VelocityField``."""

    def __init__(self, model: "WristDiffusion", cond: Float[Tensor, "B H"], trace: TraceMethod) -> None:
        self.model, self.cond, self.trace = model, cond, trace
        self.P = model._trace_matrix() if trace == "closed_form" else None

    def v(self, x: Tensor, t: int) -> Tensor:
        return self.model._v_cond(x, t, self.cond)[0]

    def v_and_div(self, x: Tensor, t: int) -> tuple[Tensor, Tensor]:
        if self.trace == "closed_form":
            v, (g1, g2) = self.model._v_cond(x, t, self.cond, derivatives=True)  # type: ignore[misc]
            return v, self.model._trace_closed_form(g1, g2, self.P)
        return self.model._v_and_div_autograd(x, t, self.cond)


class WristDiffusion(PretrainedModel):
    """Wrist-pose diffusion + joint head on seed features (module docstring). Input/outputs in camera'."""

    kind = "wrist_diffusion"
    config_class = WristDiffusionConfig

    def __init__(self, config: WristDiffusionConfig | None = None) -> None:
        config = config or WristDiffusionConfig()
        super().__init__(config)
        self.schedule = DDPMSchedule(config.schedule)
        C, (H1, H2), D = config.feature_dim, config.hidden_dims, POSE_DIM
        self.layers = nn.ModuleList([nn.Linear(D + C, H1), nn.Linear(H1, H2), nn.Linear(H2, D)])
        for layer in self.layers:
            nn.init.xavier_normal_(layer.weight)
            nn.init.zeros_(layer.bias)
        self.joint_head = ResidualNet(C + D, config.num_joints, config.joint_hidden, config.joint_blocks)
        half = C // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float64) / max(half - 1, 1))
        self.register_buffer("pe_freqs", (freqs * config.time_embed_scale).float(), persistent=False)

    # ------------------------------------------------------------------ encoding
    def encode(
        self,
        R_camera_ibs: Float[Tensor, "B 3 3"],
        t_camera_wrist: Float[Tensor, "B 3"],
        seed_point: Float[Tensor, "B 3"],
    ) -> Float[Tensor, "B 12"]:
        """x = [vec(R), s_t (t - vc(seed))] (inputs in camera', [m])."""
        c = self.config
        vc = voxel_centre(seed_point, c.voxel_size_m)
        return torch.cat([R_camera_ibs.reshape(-1, 9), c.translation_scale * (t_camera_wrist - vc)], dim=-1)

    def decode(
        self, x: Float[Tensor, "B 12"], seed_point: Float[Tensor, "B 3"]
    ) -> tuple[Float[Tensor, "B 3 3"], Float[Tensor, "B 3"]]:
        """(R_camera_ibs projected to SO(3), t_camera_wrist [m]) of pose vectors x."""
        c = self.config
        R = project_to_so3(x[:, :9].reshape(-1, 3, 3))
        return R, x[:, 9:] / c.translation_scale + voxel_centre(seed_point, c.voxel_size_m)

    def time_embedding(self, t: Int[Tensor, " B"]) -> Float[Tensor, "B C"]:
        """PE(t / T): [sin, cos] of (t / T) * time_embed_scale * 10000^(-k / (C/2 - 1))."""
        arg = (t.to(self.pe_freqs.dtype) / self.schedule.num_train_steps)[:, None] * self.pe_freqs[None]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)

    # ------------------------------------------------------------------ networks
    def velocity(
        self, x_t: Float[Tensor, "B 12"], t: Int[Tensor, " B"], features: Float[Tensor, "B C"]
    ) -> Float[Tensor, "B 12"]:
        """The v-prediction of noised poses x_t at steps t (B,) given seed features (training path)."""
        h = torch.cat([x_t, features + self.time_embedding(t)], dim=-1)
        h = F.mish(self.layers[0](h))
        h = F.mish(self.layers[1](h))
        return self.layers[2](h)

    def _cond(self, features: Tensor) -> Tensor:
        """W1c f: the first layer's feature term, the same at every sampling step; (B, H1)."""
        return features @ self.layers[0].weight[:, POSE_DIM:].T

    def _step_bias(self, t: int, like: Tensor) -> Tensor:
        """W1c PE(t) + b1 for one step shared by the batch; (H1,)."""
        pe = self.time_embedding(torch.tensor([t], device=like.device))[0].to(like.dtype)
        return self.layers[0].weight[:, POSE_DIM:] @ pe + self.layers[0].bias

    def _v_cond(
        self, x: Tensor, t: int, cond: Tensor, derivatives: bool = False
    ) -> tuple[Tensor, tuple[Tensor, Tensor] | None]:
        """v at one shared step from the precomputed feature term; with ``derivatives`` also mish'(h1), mish'(h2)
        (for the closed-form trace; that path is not differentiable)."""
        # one (B, H1) allocation: large temporaries cost page faults (measured ~10x an in-place op here)
        h1 = torch.addmm(cond, x, self.layers[0].weight[:, :POSE_DIM].T).add_(self._step_bias(t, x))
        if not derivatives:
            return self.layers[2](F.mish(self.layers[1](F.mish(h1)))), None
        a1, g1 = _mish_and_grad(h1)
        a2, g2 = _mish_and_grad(self.layers[1](a1))
        return self.layers[2](a2), (g1, g2)

    def _trace_matrix(self) -> Tensor:
        """P = W2 * (W1x W3)^T (elementwise), (H2, H1): tr(dv/dx) = mish'(h2)^T P mish'(h1)."""
        w1x = self.layers[0].weight[:, :POSE_DIM]
        return self.layers[1].weight * (w1x @ self.layers[2].weight).T

    def _trace_closed_form(self, g1: Tensor, g2: Tensor, P: Tensor | None = None) -> Tensor:
        """tr(dv/dx) = mish'(h2)^T P mish'(h1) from the two activation derivatives g1, g2; (B,)."""
        P = self._trace_matrix() if P is None else P
        return ((g2 @ P) * g1).sum(-1)

    def _v_and_div_autograd(self, x: Tensor, t: int, cond: Tensor) -> tuple[Tensor, Tensor]:
        """v and the trace of the full 12 x 12 Jacobian by 12 backward passes (the official formulation)."""
        with torch.enable_grad():
            xg = x.detach().requires_grad_(True)
            v = self._v_cond(xg, t, cond)[0]
            div = torch.zeros(x.shape[0], dtype=x.dtype, device=x.device)
            for i in range(POSE_DIM):
                (g,) = torch.autograd.grad(v[:, i].sum(), xg, retain_graph=i + 1 < POSE_DIM)
                div = div + g[:, i]
        return v.detach(), div

    def predict_joints(
        self,
        features: Float[Tensor, "B C"],
        R_camera_ibs: Float[Tensor, "B 3 3"],
        t_camera_wrist: Float[Tensor, "B 3"],
        seed_point: Float[Tensor, "B 3"],
    ) -> Float[Tensor, "B J"]:
        """Joint angles [rad] for wrist poses at seeds (the one-stage DexGraspNet 2.0 baseline's head)."""
        x = self.encode(R_camera_ibs, t_camera_wrist, seed_point)
        return self.joint_head(torch.cat([features, x], dim=-1))

    # ------------------------------------------------------------------ training
    def loss(
        self,
        features: Float[Tensor, "B C"],
        seed_point: Float[Tensor, "B 3"],
        R_camera_ibs: Float[Tensor, "B 3 3"],
        t_camera_wrist: Float[Tensor, "B 3"],
        joints: Float[Tensor, "B J"],
        generator: torch.Generator | None = None,
    ) -> dict[str, Tensor]:
        """``loss`` = diffusion_weight * MSE(v) + joint_weight * SmoothL1(joints); the terms too (scalars).

        Steps t ~ U{0..T-1} and noise from ``generator`` (CPU) or torch's global generator."""
        self._check_batch(features, seed_point)
        if joints.shape[-1] != self.config.num_joints:
            raise InputError(
                f"WristDiffusion.loss: joints have {joints.shape[-1]} columns, the model {self.config.num_joints}; "
                "set WristDiffusionConfig.num_joints to the hand's joint count"
            )
        B, dev = features.shape[0], features.device
        x0 = self.encode(R_camera_ibs, t_camera_wrist, seed_point)
        t = torch.randint(0, self.schedule.num_train_steps, (B,), generator=generator).to(dev)
        eps = torch.randn(B, POSE_DIM, generator=generator).to(dev, x0.dtype)
        x_t = self.schedule.add_noise(x0, eps, t)
        diffusion = F.mse_loss(self.velocity(x_t, t, features), self.schedule.v_target(x0, eps, t))
        joint = F.smooth_l1_loss(self.predict_joints(features, R_camera_ibs, t_camera_wrist, seed_point), joints)
        c = self.config
        return {"loss": c.diffusion_weight * diffusion + c.joint_weight * joint, "diffusion": diffusion, "joint": joint}

    def _check_batch(self, features: Tensor, seed_points: Tensor) -> None:
        if features.shape[-1] != self.config.feature_dim:
            raise InputError(
                f"WristDiffusion: features have {features.shape[-1]} channels, the model {self.config.feature_dim}; "
                "use the scene network this model was trained with (WristDiffusionConfig.feature_dim)"
            )
        if seed_points.shape[0] != features.shape[0]:
            raise InputError(
                f"WristDiffusion: {features.shape[0]} features but {seed_points.shape[0]} seed points; one per seed"
            )

    # ------------------------------------------------------------------ sampling
    def _noise(self, features: Tensor, generator: torch.Generator | None) -> Tensor:
        return torch.randn(features.shape[0], POSE_DIM, generator=generator).to(features.device, features.dtype)

    def _finish(
        self, x: Tensor, log_p: Tensor, features: Tensor, seed_points: Tensor, graspness: Tensor | None
    ) -> WristSamples:
        R, t = self.decode(x, seed_points)
        joints = self.predict_joints(features, R, t, seed_points)
        score = log_p if graspness is None else log_p + self.config.graspness_scale * graspness
        return WristSamples(R, t, joints, log_p, score, x)

    @torch.no_grad()
    def sample_ode(
        self,
        features: Float[Tensor, "B C"],
        seed_points: Float[Tensor, "B 3"],
        graspness: Float[Tensor, " B"] | None = None,
        steps: int | None = None,
        generator: torch.Generator | None = None,
        trace: TraceMethod = "autograd",
    ) -> WristSamples:
        """The official sampler: probability-flow ODE, ``steps`` (config ``ode_steps``, 200) Euler steps, exact
        log-likelihood (``trace="autograd"``: the full Jacobian as the reference; ``"closed_form"``: the same
        trace in closed form, much cheaper). One sample per seed; noise from ``generator``."""
        self._check_batch(features, seed_points)
        field = _BoundDenoiser(self, self._cond(features), trace)
        x, log_p = sample_pf_ode(field, self.schedule, self._noise(features, generator), steps or self.config.ode_steps)
        return self._finish(x, log_p, features, seed_points, graspness)

    @torch.no_grad()
    def sample_fast(
        self,
        features: Float[Tensor, "B C"],
        seed_points: Float[Tensor, "B 3"],
        graspness: Float[Tensor, " B"] | None = None,
        steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> WristSamples:
        """The default sampler: ``fast_steps`` (10) steps of DPM-Solver++(2M) (``fast_order`` 1: DDIM) with
        the exact-divergence log-likelihood along its own trajectory. Noise from ``generator``."""
        self._check_batch(features, seed_points)
        c = self.config
        field = _BoundDenoiser(self, self._cond(features), "closed_form")
        x_T = self._noise(features, generator)
        x, log_p = sample_ddim(field, self.schedule, x_T, steps or c.fast_steps, c.fast_spacing, c.fast_order)
        return self._finish(x, log_p, features, seed_points, graspness)

    def top_k(
        self, samples: WristSamples, view_index: Int[Tensor, " B"] | None = None, k: int | None = None
    ) -> list[WristSamples]:
        """The ``k`` (config ``top_k``, 5) best samples of each view by score, best first; one view when
        ``view_index`` is None, else per view 0 .. max(view_index) (a view without seeds gives an empty entry)."""
        k = k or self.config.top_k
        if view_index is None:
            return [samples.select(top_k_indices(samples.score[None], k)[0])]
        out = []
        for v in range(int(view_index.max()) + 1 if len(view_index) else 0):
            rows = torch.nonzero(view_index == v).flatten()
            best = top_k_indices(samples.score[rows][None], k)[0] if len(rows) else rows
            out.append(samples.select(rows[best]))
        return out

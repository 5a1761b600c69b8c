"""The discrete DDPM noise schedule and the conversions between its parametrizations (v, eps, x0).

A clean sample x0 is noised at integer step t in [0, T) as

    x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) eps,          eps ~ N(0, I),
    abar_t = prod_{i <= t} (1 - beta_i),

with beta linear from ``beta_start`` to ``beta_end`` (diffusers ``DDPMScheduler``'s default "linear" schedule,
which the official wrist diffusion uses: T = 1000, 1e-4 .. 0.02; reference section 3). The network predicts the
velocity v = sqrt(abar_t) eps - sqrt(1 - abar_t) x0 (v-prediction), from which

    eps = sqrt(abar_t) v + sqrt(1 - abar_t) x_t,     x0 = sqrt(abar_t) x_t - sqrt(1 - abar_t) v.

``sigma_t = sqrt((1 - abar_t) / abar_t)`` is the noise level of y = x / sqrt(abar_t), the variable in which the
deterministic DDIM update is an Euler step (``wrist_samplers``).

The schedule is computed in float64 (so the products are exact to ~1e-15) and cast to the input's dtype when a
conversion indexes it.
"""

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from cadgrasp.errors import ConfigError, InputError


@dataclass(frozen=True)
class DDPMScheduleConfig:
    num_train_steps: int = 1000
    """T, the number of discrete noise levels (official 1000)."""
    beta_start: float = 1e-4
    """beta_0 of the linear schedule (official 1e-4)."""
    beta_end: float = 0.02
    """beta_{T-1} of the linear schedule (official 0.02)."""

    def __post_init__(self) -> None:
        if isinstance(self.num_train_steps, bool) or not isinstance(self.num_train_steps, int):
            raise ConfigError("DDPMScheduleConfig", "num_train_steps", self.num_train_steps, "must be an integer")
        if self.num_train_steps < 2:
            raise ConfigError("DDPMScheduleConfig", "num_train_steps", self.num_train_steps, "must be >= 2")
        if not 0 < self.beta_start <= self.beta_end < 1:
            raise ConfigError(
                "DDPMScheduleConfig",
                "beta_start",
                (self.beta_start, self.beta_end),
                "need 0 < beta_start <= beta_end < 1",
            )


class DDPMSchedule:
    """Betas and cumulative alphas of a linear DDPM schedule, with the v / eps / x0 conversions.

    Every conversion takes ``t`` as an int64 tensor of step indices broadcastable against the batch dimension
    of ``x`` (shape (B,) for x of shape (B, D)), or a Python int for one step shared by the batch.
    """

    def __init__(self, config: DDPMScheduleConfig | None = None) -> None:
        self.config = config or DDPMScheduleConfig()
        c = self.config
        self.num_train_steps = c.num_train_steps
        self.betas = torch.linspace(c.beta_start, c.beta_end, c.num_train_steps, dtype=torch.float64)
        """(T,) beta_t."""
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)
        """(T,) abar_t."""

    # ------------------------------------------------------------------ per-step coefficients
    def _coef(self, values: Tensor, t: Tensor | int, like: Tensor) -> Tensor:
        """values[t] shaped (B, 1, ..., 1) to broadcast against ``like`` (B, ...), in ``like``'s dtype/device."""
        if isinstance(t, int):
            self._check_index(t)
            return torch.as_tensor(float(values[t]), dtype=like.dtype, device=like.device)
        if t.dtype not in (torch.int64, torch.int32):
            raise InputError(f"DDPMSchedule: step indices must be an integer tensor, got {t.dtype}; pass t.long()")
        if t.numel() and (int(t.min()) < 0 or int(t.max()) >= self.num_train_steps):
            raise InputError(
                f"DDPMSchedule: step index out of range [{int(t.min())}, {int(t.max())}]; "
                f"valid steps are 0 .. {self.num_train_steps - 1}"
            )
        out = values.to(like.device)[t.to(like.device)].to(like.dtype)
        return out.reshape(out.shape + (1,) * (like.dim() - out.dim()))

    def _check_index(self, t: int) -> None:
        if not 0 <= t < self.num_train_steps:
            raise InputError(f"DDPMSchedule: step {t} out of range; valid steps are 0 .. {self.num_train_steps - 1}")

    def alpha_bar(self, t: int) -> float:
        """abar_t as a Python float (float64 precision)."""
        self._check_index(t)
        return float(self.alphas_cumprod[t])

    def beta(self, t: int) -> float:
        """beta_t as a Python float."""
        self._check_index(t)
        return float(self.betas[t])

    def sigma(self, t: int) -> float:
        """sigma_t = sqrt((1 - abar_t) / abar_t), the noise level of x / sqrt(abar_t)."""
        a = self.alpha_bar(t)
        return math.sqrt((1.0 - a) / a)

    # ------------------------------------------------------------------ conversions, x of shape (B, ...)
    def add_noise(self, x0: Tensor, eps: Tensor, t: Tensor | int) -> Tensor:
        """x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) eps."""
        a = self._coef(self.alphas_cumprod, t, x0)
        return a.sqrt() * x0 + (1 - a).sqrt() * eps

    def v_target(self, x0: Tensor, eps: Tensor, t: Tensor | int) -> Tensor:
        """v = sqrt(abar_t) eps - sqrt(1 - abar_t) x0 (the regression target of v-prediction)."""
        a = self._coef(self.alphas_cumprod, t, x0)
        return a.sqrt() * eps - (1 - a).sqrt() * x0

    def eps_from_v(self, x_t: Tensor, v: Tensor, t: Tensor | int) -> Tensor:
        """eps = sqrt(abar_t) v + sqrt(1 - abar_t) x_t."""
        a = self._coef(self.alphas_cumprod, t, x_t)
        return a.sqrt() * v + (1 - a).sqrt() * x_t

    def x0_from_v(self, x_t: Tensor, v: Tensor, t: Tensor | int) -> Tensor:
        """x0 = sqrt(abar_t) x_t - sqrt(1 - abar_t) v."""
        a = self._coef(self.alphas_cumprod, t, x_t)
        return a.sqrt() * x_t - (1 - a).sqrt() * v

    def v_from_eps(self, x_t: Tensor, eps: Tensor, t: Tensor | int) -> Tensor:
        """v of a noise prediction: v = (eps - sqrt(1 - abar_t) x_t) / sqrt(abar_t)."""
        a = self._coef(self.alphas_cumprod, t, x_t)
        return (eps - (1 - a).sqrt() * x_t) / a.sqrt()

    def x0_from_eps(self, x_t: Tensor, eps: Tensor, t: Tensor | int) -> Tensor:
        """x0 = (x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t)."""
        a = self._coef(self.alphas_cumprod, t, x_t)
        return (x_t - (1 - a).sqrt() * eps) / a.sqrt()

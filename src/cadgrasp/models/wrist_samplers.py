"""Deterministic samplers with log-likelihood for a v-prediction DDPM in R^D (the wrist diffusion's D = 12).

Both samplers integrate the probability-flow ODE of the variance-preserving diffusion from x_T ~ N(0, I) to
x_0 and track log p(x_0) by the instantaneous change of variables, d log p(x(t)) / dt = -div f (Chen et al.
2018; Song et al. 2021). They need, at a step t, the velocity v(x_t, t) and the exact trace of its Jacobian
dv/dx (``VelocityField``): from v, eps = sqrt(abar) v + sqrt(1 - abar) x, so div eps = sqrt(abar) div v +
sqrt(1 - abar) D.

* :func:`sample_pf_ode`: the official sampler (reference section 3, ``GaussianDiffusion1D.sample``): explicit
  Euler in continuous time t in [0, 1] with beta(t) = T beta_t, steps of ``T / steps`` discrete indices
  (200 steps: t = 995, 990, ..., 0, dt = 0.005):
  score = -eps / sqrt(1 - abar), f = -1/2 beta (x + score), x <- x - f dt, log p <- log p + div f dt.
* :func:`sample_ddim`: the fast default: a deterministic few-step solver of the same ODE written in
  y = x / sqrt(abar), dy/dsigma = eps(x), sigma = sqrt((1 - abar) / abar): DDIM (eta = 0, its exact
  exponential-integrator step; ``order=1``) or DPM-Solver++(2M) (``order=2``, the default, same cost: one
  evaluation per step; DDIM at 10 steps shrinks a Gaussian's spread to 0.76, 2M keeps it at 1.00 - 1.03, see
  the tests). The log-density integral, int div_y eps dsigma with div_y eps = sqrt(abar) div_x eps, is taken by
  the trapezoid rule in log sigma over the same nodes (the integrand sigma div_y eps is a smooth sigmoid-like
  function of log sigma: for a Gaussian of std s it is sum_d sigma^2 / (s_d^2 + sigma^2)), so the likelihood
  costs no network evaluation beyond the sample's.

Shapes: x (B, D); log-probabilities (B,) in nats, in the x-space density.
"""

import math
from typing import Literal, Protocol, runtime_checkable

import torch
from jaxtyping import Float
from torch import Tensor

from cadgrasp.errors import ConfigError
from cadgrasp.models.ddpm import DDPMSchedule

DDIMSpacing = Literal["log_sigma", "trailing"]


@runtime_checkable
class VelocityField(Protocol):
    """A v-prediction denoiser bound to its conditioning, evaluated at one shared step index."""

    def v(self, x: Float[Tensor, "B D"], t: int) -> Float[Tensor, "B D"]:
        """v(x_t, t)."""
        ...

    def v_and_div(self, x: Float[Tensor, "B D"], t: int) -> tuple[Float[Tensor, "B D"], Float[Tensor, " B"]]:
        """v(x_t, t) and the exact trace of dv/dx_t per row."""
        ...


def standard_normal_log_prob(x: Float[Tensor, "B D"]) -> Float[Tensor, " B"]:
    """log N(x; 0, I) [nats]."""
    return -0.5 * (x * x).sum(-1) - 0.5 * x.shape[-1] * math.log(2 * math.pi)


def pf_ode_steps(schedule: DDPMSchedule, steps: int) -> list[int]:
    """The official step indices: T - T/steps, ..., T/steps, 0 (200 steps of 1000: 995, 990, ..., 0)."""
    T = schedule.num_train_steps
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1 or T % steps:
        raise ConfigError("sample_pf_ode", "steps", steps, f"must be a positive divisor of {T} (official 200)")
    stride = T // steps
    return list(range(T - stride, -1, -stride))


def sample_pf_ode(
    field: VelocityField, schedule: DDPMSchedule, x_T: Float[Tensor, "B D"], steps: int = 200
) -> tuple[Float[Tensor, "B D"], Float[Tensor, " B"]]:
    """x_0 and log p(x_0) by the official explicit-Euler probability-flow ODE (module docstring)."""
    T = schedule.num_train_steps
    D = x_T.shape[-1]
    ts = pf_ode_steps(schedule, steps)
    dt = (T // steps) / T
    x = x_T
    log_p = standard_normal_log_prob(x_T)
    for t in ts:
        a, beta = schedule.alpha_bar(t), T * schedule.beta(t)
        sa, s1a = math.sqrt(a), math.sqrt(1.0 - a)
        v, div_v = field.v_and_div(x, t)
        eps = sa * v + s1a * x
        div_eps = sa * div_v + s1a * D
        score, div_score = -eps / s1a, -div_eps / s1a
        f = -0.5 * beta * (x + score)
        div_f = -0.5 * beta * (D + div_score)
        x = x - f * dt
        log_p = log_p + div_f * dt
    return x, log_p


def ddim_steps(schedule: DDPMSchedule, steps: int, spacing: DDIMSpacing = "log_sigma") -> list[int]:
    """Descending step indices of a ``steps``-step DDIM run, each evaluated once.

    ``log_sigma``: nodes as evenly spaced in log sigma as integer steps allow, from T - 1 down to 0 (the last
    evaluation is at the smallest noise level, so x0 = x0_hat(x_0-ish) is nearly exact and the likelihood
    integral is cut at sigma_0 ~ 0.01). ``trailing``: T - 1, T - 1 - T/steps, ... (diffusers' "trailing")."""
    T = schedule.num_train_steps
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= T:
        raise ConfigError("sample_ddim", "steps", steps, f"must be an integer in 1 .. {T} (default 10)")
    if spacing == "trailing":
        return sorted({int(round(T - i * T / steps)) - 1 for i in range(steps)}, reverse=True)
    if spacing != "log_sigma":
        raise ConfigError("sample_ddim", "spacing", spacing, "must be 'log_sigma' or 'trailing'")
    a = schedule.alphas_cumprod
    log_sigma = 0.5 * torch.log((1 - a) / a)  # increasing in t
    if steps == 1:
        return [T - 1]
    targets = torch.linspace(float(log_sigma[-1]), float(log_sigma[0]), steps, dtype=torch.float64)
    idx = torch.searchsorted(log_sigma, targets).clamp(0, T - 1)
    out: list[int] = []
    for i in idx.tolist():  # keep them distinct and descending even where integer steps crowd (small sigma)
        i = min(i, out[-1] - 1) if out else i
        out.append(max(i, 0))
    out[-1] = 0
    if len(set(out)) != len(out):
        raise ConfigError("sample_ddim", "steps", steps, f"too many steps for {T} noise levels")
    return out


def sample_ddim(
    field: VelocityField,
    schedule: DDPMSchedule,
    x_T: Float[Tensor, "B D"],
    steps: int = 10,
    spacing: DDIMSpacing = "log_sigma",
    order: int = 2,
) -> tuple[Float[Tensor, "B D"], Float[Tensor, " B"]]:
    """x_0 and log p(x_0) by a deterministic few-step solver with the trapezoid log-density integral.

    ``order=1`` is DDIM (eta = 0); ``order=2`` the second-order multistep DPM-Solver++(2M) (Lu et al. 2022,
    data prediction), which costs the same one evaluation per step: in y = x / sqrt(abar), with
    rho = sigma_next / sigma, y_next = rho y + (1 - rho) D where D = x0_hat (DDIM) or the linear extrapolation
    (1 + 1/(2r)) x0_hat_i - 1/(2r) x0_hat_{i-1}, r = the ratio of the previous to the current log-sigma step.
    """
    if order not in (1, 2):
        raise ConfigError("sample_ddim", "order", order, "must be 1 (DDIM) or 2 (DPM-Solver++ 2M)")
    D = x_T.shape[-1]
    ts = ddim_steps(schedule, steps, spacing)
    a_T = schedule.alpha_bar(ts[0])
    y = x_T / math.sqrt(a_T)
    # density of y = x / sqrt(abar) at the start: p_y = p_x * abar^(D/2)
    log_p = standard_normal_log_prob(x_T) + 0.5 * D * math.log(a_T)
    prev_h: Tensor | None = None
    prev_x0: Tensor | None = None
    prev_step = 0.0
    log_sigmas = [0.5 * math.log((1.0 - schedule.alpha_bar(t)) / schedule.alpha_bar(t)) for t in ts]
    for i, t in enumerate(ts):
        a = schedule.alpha_bar(t)
        sa, s1a = math.sqrt(a), math.sqrt(1.0 - a)
        x = sa * y
        v, div_v = field.v_and_div(x, t)
        x0 = sa * x - s1a * v
        h = (s1a / sa) * sa * (sa * div_v + s1a * D)  # sigma * div_y eps: the log-density integrand in log sigma
        if prev_h is not None:
            log_p = log_p + 0.5 * (prev_h + h) * (log_sigmas[i - 1] - log_sigmas[i])
        if i + 1 == len(ts):
            # last stretch sigma_last -> 0: the integrand in sigma is ~ constant there (h / sigma)
            return x0, log_p + h
        step = log_sigmas[i] - log_sigmas[i + 1]
        rho = math.exp(-step)
        d = x0
        if order == 2 and prev_x0 is not None and i + 2 < len(ts):  # lower order on the last step (stability)
            r = prev_step / step
            d = (1 + 0.5 / r) * x0 - (0.5 / r) * prev_x0
        y = rho * y + (1 - rho) * d
        prev_h, prev_x0, prev_step = h, x0, step
    raise AssertionError("unreachable")


def project_to_so3(M: Float[Tensor, "B 3 3"]) -> Float[Tensor, "B 3 3"]:
    """The rotation nearest to each matrix in the Frobenius norm (SVD, det forced to +1)."""
    U, _, Vh = torch.linalg.svd(M)
    d = torch.det(U @ Vh)
    ones = torch.ones_like(d)
    S = torch.diag_embed(torch.stack([ones, ones, d], dim=-1))
    return U @ S @ Vh

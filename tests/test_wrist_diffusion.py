"""Wrist-pose diffusion: the DDPM schedule, the two samplers against a toy distribution with a known density,
the model's closed-form Jacobian trace, determinism, overfit and save/load (models/ddpm.py,
models/wrist_samplers.py, models/wrist_diffusion.py).

The toy: a 12-D mixture of axis-aligned Gaussians. Its noised marginals are mixtures too, so the exact score,
its divergence and hence the exact v-prediction field are analytic: the samplers run on the true denoiser and
their log-likelihoods are compared with the exact log-density (tolerances measured on these seeds, with
margin: PF-ODE 200 steps: mean |err| 0.03 nats on one Gaussian; fast 10 steps: a near-constant offset of
0.23 nats, spread 0.10).
"""

import math

import pytest
import torch

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.models.ddpm import DDPMSchedule, DDPMScheduleConfig
from cadgrasp.models.wrist_diffusion import WristDiffusion, WristDiffusionConfig, top_k_indices, voxel_centre
from cadgrasp.models.wrist_samplers import ddim_steps, project_to_so3, sample_ddim, sample_pf_ode

D = 12


# ---------------------------------------------------------------------------------------------- schedule
def test_schedule_matches_the_closed_form():
    s = DDPMSchedule()
    betas = [1e-4 + i * (0.02 - 1e-4) / 999 for i in range(1000)]
    assert torch.allclose(s.betas, torch.tensor(betas, dtype=torch.float64), rtol=0, atol=1e-15)
    for t in (0, 1, 10, 500, 999):
        expect = math.exp(sum(math.log1p(-b) for b in betas[: t + 1]))
        assert s.alpha_bar(t) == pytest.approx(expect, rel=1e-12)
        assert s.sigma(t) == pytest.approx(math.sqrt((1 - expect) / expect), rel=1e-12)
    # diffusers' DDPMScheduler (linear, 1e-4 .. 0.02, 1000 steps): alphas_cumprod[-1] = 4.0358e-05
    assert s.alpha_bar(999) == pytest.approx(4.0358e-5, rel=1e-4)
    assert s.alpha_bar(0) == pytest.approx(0.9999, rel=1e-12)


def test_conversions_round_trip():
    s = DDPMSchedule()
    g = torch.Generator().manual_seed(1)
    x0, eps = torch.randn(64, D, generator=g, dtype=torch.float64), torch.randn(64, D, generator=g, dtype=torch.float64)
    t = torch.randint(0, 1000, (64,), generator=g)
    x_t = s.add_noise(x0, eps, t)
    v = s.v_target(x0, eps, t)
    assert torch.allclose(s.eps_from_v(x_t, v, t), eps, atol=1e-10)
    assert torch.allclose(s.x0_from_v(x_t, v, t), x0, atol=1e-10)
    assert torch.allclose(s.v_from_eps(x_t, eps, t), v, atol=1e-8)
    assert torch.allclose(s.x0_from_eps(x_t, eps, t[:, None].expand(-1, 1)[:, 0]), x0, atol=1e-6)
    # a shared Python-int step equals the per-row tensor form
    assert torch.equal(s.add_noise(x0, eps, 300), s.add_noise(x0, eps, torch.full((64,), 300)))
    # v, eps and x0 span the same 2-D space: |v|^2 + |x_t|^2 = |eps|^2 + |x0|^2 (the rotation by arccos sqrt(abar))
    assert torch.allclose((v * v + x_t * x_t).sum(-1), (eps * eps + x0 * x0).sum(-1), atol=1e-9)


def test_schedule_rejects_bad_input():
    s = DDPMSchedule()
    with pytest.raises(InputError, match="0 .. 999"):
        s.add_noise(torch.zeros(2, D), torch.zeros(2, D), torch.tensor([0, 1000]))
    with pytest.raises(InputError, match="integer tensor"):
        s.add_noise(torch.zeros(2, D), torch.zeros(2, D), torch.tensor([0.0, 1.0]))
    with pytest.raises(ConfigError, match="beta_start"):
        DDPMScheduleConfig(beta_start=0.1, beta_end=0.01)
    with pytest.raises(ConfigError, match="divisor"):
        sample_pf_ode(_gaussian(), s, torch.zeros(1, D, dtype=torch.float64), steps=7)


def test_fast_step_grids():
    s = DDPMSchedule()
    for n in (1, 5, 10, 30):
        ts = ddim_steps(s, n, "log_sigma")
        assert len(ts) == n and ts[0] == 999 and ts == sorted(set(ts), reverse=True)
        assert n == 1 or ts[-1] == 0
    assert ddim_steps(s, 10, "trailing") == [999, 899, 799, 699, 599, 499, 399, 299, 199, 99]


# ---------------------------------------------------------------------------------------------- toy
class MixtureField:
    """The exact v-prediction field of x0 ~ sum_k w_k N(mu_k, diag s_k^2) under the DDPM schedule."""

    def __init__(self, schedule, w, mu, s):
        self.sched, self.logw, self.mu, self.s = schedule, torch.log(w), mu, s  # (K,), (K, D), (K, D)

    def log_prob(self, x, t=None):
        a = 1.0 if t is None else self.sched.alpha_bar(t)
        var = a * self.s**2 + 1 - a  # (K, D)
        diff = x[:, None] - math.sqrt(a) * self.mu[None]  # (B, K, D)
        comp = (-0.5 * diff**2 / var - 0.5 * torch.log(2 * math.pi * var)).sum(-1)
        return torch.logsumexp(comp + self.logw, dim=-1)

    def score_and_div(self, x, t):
        a = self.sched.alpha_bar(t)
        var = a * self.s**2 + 1 - a
        diff = x[:, None] - math.sqrt(a) * self.mu[None]
        comp = (-0.5 * diff**2 / var - 0.5 * torch.log(2 * math.pi * var)).sum(-1) + self.logw
        r = torch.softmax(comp, dim=-1)  # (B, K) responsibilities
        sk = -diff / var  # (B, K, D) component scores
        score = (r[..., None] * sk).sum(1)
        # div(sum r_k s_k) = sum r_k |s_k|^2 - |s|^2 + sum r_k div s_k
        div = (r * (sk * sk).sum(-1)).sum(-1) - (score * score).sum(-1) + (r * (-1 / var).sum(-1)).sum(-1)
        return score, div

    def v_and_div(self, x, t):
        a = self.sched.alpha_bar(t)
        sa, s1a = math.sqrt(a), math.sqrt(1 - a)
        score, div_s = self.score_and_div(x, t)
        eps, div_eps = -s1a * score, -s1a * div_s
        return (eps - s1a * x) / sa, (div_eps - s1a * x.shape[-1]) / sa

    def v(self, x, t):
        return self.v_and_div(x, t)[0]


def _gaussian(seed=0):
    g = torch.Generator().manual_seed(seed)
    mu = torch.randn(1, D, generator=g, dtype=torch.float64) * 0.5
    s = torch.rand(1, D, generator=g, dtype=torch.float64) + 0.2
    return MixtureField(DDPMSchedule(), torch.ones(1, dtype=torch.float64), mu, s)


def _mixture(seed=0, K=3):
    g = torch.Generator().manual_seed(seed)
    mu = torch.randn(K, D, generator=g, dtype=torch.float64)
    s = torch.rand(K, D, generator=g, dtype=torch.float64) * 0.4 + 0.3
    w = torch.softmax(torch.randn(K, generator=g, dtype=torch.float64), 0)
    return MixtureField(DDPMSchedule(), w, mu, s)


def test_mixture_field_divergence_is_the_jacobian_trace():
    field = _mixture()
    x = torch.randn(5, D, dtype=torch.float64)
    for t in (3, 400, 990):
        J = torch.func.vmap(torch.func.jacrev(lambda xi, t=t: field.v(xi[None], t)[0]))(x)
        assert torch.allclose(field.v_and_div(x, t)[1], J.diagonal(dim1=-2, dim2=-1).sum(-1), atol=1e-9)


def _noise(n, seed=0):
    return torch.randn(n, D, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def test_pf_ode_log_likelihood_and_moments_on_a_gaussian():
    field = _gaussian()
    x, log_p = sample_pf_ode(field, field.sched, _noise(2048), steps=200)
    err = log_p - field.log_prob(x)
    assert err.abs().mean() < 0.06 and err.abs().max() < 0.25  # measured 0.027 / 0.089
    assert (x.mean(0) - field.mu[0]).abs().max() < 0.05
    ratio = x.std(0) / field.s[0]
    assert (ratio - 1).abs().max() < 0.05


def test_fast_sampler_on_a_gaussian_beats_ddim_and_tracks_the_density():
    field = _gaussian()
    x_T = _noise(4096)
    x, log_p = sample_ddim(field, field.sched, x_T, steps=10, order=2)
    err = log_p - field.log_prob(x)
    assert err.abs().mean() < 0.4 and err.std() < 0.2  # measured 0.23 (an offset) and 0.10
    ratio = x.std(0) / field.s[0]
    assert (ratio - 1).abs().max() < 0.06  # measured 1.00 .. 1.03
    assert (x.mean(0) - field.mu[0]).abs().max() < 0.05
    x1, _ = sample_ddim(field, field.sched, x_T, steps=10, order=1)
    assert (x1.std(0) / field.s[0]).max() < 0.85  # DDIM at 10 steps shrinks the spread (measured 0.76 .. 0.78)


def test_fast_sampler_agrees_with_the_ode_on_a_mixture():
    """Same noise through both samplers: the fast log-likelihood ranks the samples as the ODE's does, each is
    close to the exact mixture density at its own sample, and more fast steps converge to the ODE.
    Measured on this seed (2048 samples, 8 "views" of 256 seeds): ODE median |err| 0.05 nats; fast 10 steps:
    median |err| 0.37, Spearman with the ODE's log p 0.955, top-5 overlap 0.85; 20 steps: 0.14, 0.994, 0.925."""
    field = _mixture()
    x_T = _noise(2048, seed=3)
    xo, lpo = sample_pf_ode(field, field.sched, x_T, steps=200)
    assert (lpo - field.log_prob(xo)).abs().median() < 0.1
    rank = lambda v: v.argsort().argsort().double()  # noqa: E731
    spearman, overlap = {}, {}
    for n in (10, 20):
        xf, lpf = sample_ddim(field, field.sched, x_T, steps=n)
        assert (lpf - field.log_prob(xf)).abs().median() < (0.5 if n == 10 else 0.25)
        spearman[n] = torch.corrcoef(torch.stack([rank(lpo), rank(lpf)]))[0, 1].item()
        ko, kf = top_k_indices(lpo.view(8, 256), 5), top_k_indices(lpf.view(8, 256), 5)
        overlap[n] = sum(len(set(ko[v].tolist()) & set(kf[v].tolist())) for v in range(8)) / 40
    assert spearman[10] > 0.93 and overlap[10] >= 0.75
    assert spearman[20] > max(spearman[10], 0.98) and overlap[20] >= 0.85


# ---------------------------------------------------------------------------------------------- model
def _small(**kw):
    cfg = dict(feature_dim=8, hidden_dims=(32, 16), num_joints=4, joint_hidden=16, ode_steps=20, fast_steps=6)
    cfg.update(kw)
    return WristDiffusionConfig(**cfg)


def _inputs(n, C=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, C, generator=g), torch.rand(n, 3, generator=g) * 0.2 - 0.1, torch.rand(n, generator=g)


def test_closed_form_trace_is_the_jacobian_trace():
    torch.manual_seed(0)
    m = WristDiffusion(_small()).double()
    f, _, _ = _inputs(6)
    f = f.double()
    cond = m._cond(f)
    x = torch.randn(6, D, dtype=torch.float64)
    for t in (0, 250, 999):
        v, (g1, g2) = m._v_cond(x, t, cond, derivatives=True)
        v_ag, div_ag = m._v_and_div_autograd(x, t, cond)
        assert torch.allclose(m._trace_closed_form(g1, g2), div_ag, atol=1e-12)
        assert torch.allclose(v, m._v_cond(x, t, cond)[0], atol=1e-12)  # fused mish = F.mish
        assert torch.allclose(v, m.velocity(x, torch.full((6,), t), f), atol=1e-12)  # sampling path = training path
        assert torch.allclose(v, v_ag, atol=1e-12)


def test_fused_mish_and_its_derivative():
    from cadgrasp.models.wrist_diffusion import _mish_and_grad

    for dtype, tol in ((torch.float64, 1e-12), (torch.float32, 2e-6)):
        h = torch.linspace(-60, 60, 20001, dtype=dtype).requires_grad_(True)
        ref = torch.nn.functional.mish(h)
        (grad,) = torch.autograd.grad(ref.sum(), h)
        a, g = _mish_and_grad(h.detach().clone())
        assert torch.allclose(a, ref.detach(), atol=tol * 10, rtol=tol) and torch.allclose(g, grad, atol=tol * 10)


def test_samples_shapes_rotations_determinism():
    torch.manual_seed(0)
    m = WristDiffusion(_small()).eval()
    f, p, gr = _inputs(50)
    a = m.sample_fast(f, p, gr, generator=torch.Generator().manual_seed(7))
    b = m.sample_fast(f, p, gr, generator=torch.Generator().manual_seed(7))
    c = m.sample_fast(f, p, gr, generator=torch.Generator().manual_seed(8))
    for k in a.__dataclass_fields__:
        assert torch.equal(getattr(a, k), getattr(b, k))
    assert not torch.equal(a.x, c.x)
    assert a.R_camera_ibs.shape == (50, 3, 3) and a.t_camera_wrist.shape == (50, 3) and a.joints.shape == (50, 4)
    assert a.log_prob.shape == a.score.shape == (50,)
    assert torch.allclose(torch.det(a.R_camera_ibs), torch.ones(50), atol=1e-5)
    eye = torch.eye(3).expand(50, 3, 3)
    assert torch.allclose(a.R_camera_ibs @ a.R_camera_ibs.transpose(1, 2), eye, atol=1e-5)
    assert torch.allclose(a.score, a.log_prob + 5.0 * gr)
    o1 = m.sample_ode(f, p, gr, generator=torch.Generator().manual_seed(7), trace="closed_form")
    o2 = m.sample_ode(f, p, gr, generator=torch.Generator().manual_seed(7), trace="autograd")
    assert torch.allclose(o1.x, o2.x, atol=1e-5) and torch.allclose(o1.log_prob, o2.log_prob, atol=1e-3)


def test_top_k_per_view():
    torch.manual_seed(0)
    m = WristDiffusion(_small(top_k=2)).eval()
    f, p, gr = _inputs(9)
    s = m.sample_fast(f, p, gr)
    view = torch.tensor([0, 0, 0, 2, 2, 2, 2, 0, 2])
    top = m.top_k(s, view)
    assert [len(x) for x in top] == [2, 0, 2]
    for v, sel in ((0, top[0]), (2, top[2])):
        best = s.score[view == v].sort(descending=True).values[:2]
        assert torch.equal(sel.score, best)
    assert torch.equal(m.top_k(s)[0].score, s.score.sort(descending=True).values[:2])
    with pytest.raises(InputError, match="positive integer"):
        top_k_indices(s.score[None], 0)


def test_encoding_round_trip_and_voxel_centre():
    m = WristDiffusion(_small())
    p = torch.tensor([[0.0012, -0.0031, 0.4999], [0.01, 0.02, 0.3]])
    vc = voxel_centre(p, 0.005)
    assert ((p - vc).abs() <= 0.0025 + 1e-7).all()
    assert torch.allclose(vc[0], torch.tensor([0.0025, -0.0025, 0.4975]))
    R = project_to_so3(torch.randn(2, 3, 3, generator=torch.Generator().manual_seed(0)))
    t = p + torch.tensor([[0.05, 0.0, -0.02], [0.0, 0.08, 0.0]])
    x = m.encode(R, t, p)
    assert torch.allclose(x[:, 9:], 25 * (t - vc))
    R2, t2 = m.decode(x, p)
    assert torch.allclose(R2, R, atol=1e-5) and torch.allclose(t2, t, atol=1e-6)


def test_so3_projection():
    M = torch.randn(200, 3, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    R = project_to_so3(M)
    assert torch.allclose(torch.det(R), torch.ones(200, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(200, 3, 3), atol=1e-12)
    assert torch.allclose(project_to_so3(R), R, atol=1e-12)  # rotations are fixed points
    reflect = torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64))[None]
    assert torch.det(project_to_so3(reflect))[0] == pytest.approx(1.0)


def test_config_and_input_errors():
    with pytest.raises(ConfigError, match="hidden_dims"):
        WristDiffusionConfig(hidden_dims=(64, 0))
    with pytest.raises(ConfigError, match="ode_steps"):
        WristDiffusionConfig(ode_steps=300)
    with pytest.raises(ConfigError, match="fast_order"):
        WristDiffusionConfig(fast_order=3)
    m = WristDiffusion(_small())
    f, p, _ = _inputs(3, C=6)
    with pytest.raises(InputError, match="feature_dim"):
        m.sample_fast(f, p)
    f, p, _ = _inputs(3)
    with pytest.raises(InputError, match="num_joints"):
        m.loss(f, p, torch.eye(3).expand(3, 3, 3), p, torch.zeros(3, 16))


def _tiny_set(n=32, seed=0):
    """Two seed features, each with its own wrist pose (a 2-mode conditional distribution)."""
    g = torch.Generator().manual_seed(seed)
    f, p, _ = _inputs(2, seed=seed)
    R = project_to_so3(torch.randn(2, 3, 3, generator=g))
    t = p + 0.05 * torch.randn(2, 3, generator=g)
    q = torch.rand(2, 4, generator=g)
    i = torch.arange(n) % 2
    return f[i], p[i], R[i], t[i], q[i]


@pytest.mark.slow
def test_tiny_set_overfit_and_the_learned_pose():
    """400 Adam steps (lr 1e-2, cosine) on 64 copies of two (feature, pose) pairs: the loss falls > 5x (measured
    7.5x) and the fast sampler returns the memorized poses (measured 0.13 / 0.10 rad, 10 / 21 mm)."""
    torch.manual_seed(0)
    m = WristDiffusion(_small(hidden_dims=(64, 64)))
    f, p, R, t, q = _tiny_set(64)
    opt = torch.optim.Adam(m.parameters(), lr=1e-2)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, 400)
    g = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(400):
        out = m.loss(f, p, R, t, q, generator=g)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        sched.step()
        losses.append(out["loss"].item())
    assert sum(losses[-20:]) < sum(losses[:20]) / 5
    m.eval()
    s = m.sample_fast(f[:2], p[:2], generator=torch.Generator().manual_seed(1))
    cos = ((s.R_camera_ibs.transpose(1, 2) @ R[:2]).diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2
    assert (torch.arccos(cos.clamp(-1, 1)) < 0.3).all()
    assert ((s.t_camera_wrist - t[:2]).norm(dim=-1) < 0.04).all()
    assert torch.allclose(m.predict_joints(f[:2], R[:2], t[:2], p[:2]), q[:2], atol=0.1)


def test_save_load_round_trip_identical_samples(tmp_path):
    torch.manual_seed(0)
    m = WristDiffusion(_small()).eval()
    f, p, gr = _inputs(20)
    m.save_pretrained(tmp_path / "wrist")
    m2 = WristDiffusion.from_pretrained(tmp_path / "wrist")
    assert m2.config == m.config
    a = m.sample_fast(f, p, gr, generator=torch.Generator().manual_seed(3))
    b = m2.sample_fast(f, p, gr, generator=torch.Generator().manual_seed(3))
    for k in a.__dataclass_fields__:
        assert torch.equal(getattr(a, k), getattr(b, k))


# ---------------------------------------------------------------------------------------------- task
def test_task_loss_uses_frozen_features_at_seeds_and_valid_grasps_only(box_root):
    from cadgrasp.training.wrist_task import WristTask

    task = WristTask()
    model_cfg, data_cfg, _ = task.presets["ci"]
    ds = task.build_dataset(box_root, data_cfg, None)
    items = [ds.sample(i) for i in range(len(ds))]
    batch = task.collate(items)
    assert batch["t_camera_wrist"].shape == batch["seed_point"].shape and batch["grasp_valid"].any()
    batch["grasp_valid"][0, ::2] = False  # half of view 0 becomes padding
    model = task.build_model(model_cfg)
    scene_before = {k: v.clone() for k, v in task.scene_net.state_dict().items()}
    torch.manual_seed(5)
    out = task.loss(model, batch)
    out["loss"].backward()
    assert all(p.grad is None for p in task.scene_net.parameters())  # frozen
    assert all(p.grad is not None for p in model.parameters())
    assert out["valid_grasps"].item() == batch["grasp_valid"].sum().item()
    # the same loss by hand: features of the seeds, valid rows only, same noise
    feats = task.scene_net(batch["points"], batch["pixel_index"], batch["image_hw"][0]).features
    v = batch["grasp_valid"]
    f = torch.stack([feats[b, batch["seed_index"][b]] for b in range(len(items))])[v]
    torch.manual_seed(5)
    ref = model.loss(
        f, batch["seed_point"][v], batch["R_camera_ibs"][v], batch["t_camera_wrist"][v], batch["joints"][v]
    )
    assert torch.allclose(out["loss"], ref["loss"])
    assert all(torch.equal(scene_before[k], v) for k, v in task.scene_net.state_dict().items())
    # a batch without any valid grasp trains nothing but still runs
    batch["grasp_valid"][:] = False
    assert task.loss(model, batch)["loss"].item() == 0.0


def test_ci_preset_end_to_end_and_a_saved_scene_net(box_root, tmp_path):
    from cadgrasp.training.trainer import train
    from cadgrasp.training.wrist_task import TASK, WristTask, load_scene_net

    summary = train(TASK, box_root, "ci", tmp_path / "run")
    assert summary["steps"] == 6 and summary["samples_per_s"] > 0
    m = WristDiffusion.from_pretrained(tmp_path / "run")
    s = m.sample_fast(torch.randn(3, 8), torch.zeros(3, 3))
    assert s.R_camera_ibs.shape == (3, 3, 3)
    # a scene network from a folder (as the cpu/gpu presets load it), and a feature size that does not fit
    _, data_cfg, _ = WristTask.presets["ci"]
    load_scene_net(data_cfg).save_pretrained(tmp_path / "scene")
    task = WristTask()
    from dataclasses import replace

    ds = task.build_dataset(box_root, replace(data_cfg, scene_weights=str(tmp_path / "scene"), random_scene=None), None)
    batch = task.collate([ds.sample(0)])
    with pytest.raises(InputError, match="feature_dim=8"):
        task.loss(WristDiffusion(_small(feature_dim=16)), batch)
    with pytest.raises(ConfigError, match="exactly one"):
        replace(data_cfg, scene_weights="x")


@pytest.mark.gpu
def test_samplers_on_cuda_match_cpu():
    torch.manual_seed(0)
    m = WristDiffusion(_small()).eval()
    f, p, gr = _inputs(64)
    a = m.sample_fast(f, p, gr, generator=torch.Generator().manual_seed(0))
    o = m.sample_ode(f, p, gr, generator=torch.Generator().manual_seed(0), trace="closed_form")
    m.to("cuda")
    b = m.sample_fast(f.cuda(), p.cuda(), gr.cuda(), generator=torch.Generator().manual_seed(0))
    o2 = m.sample_ode(f.cuda(), p.cuda(), gr.cuda(), generator=torch.Generator().manual_seed(0), trace="autograd")
    assert torch.allclose(a.x, b.x.cpu(), atol=1e-3) and torch.allclose(a.log_prob, b.log_prob.cpu(), atol=1e-2)
    assert torch.allclose(o.x, o2.x.cpu(), atol=1e-3) and torch.allclose(o.log_prob, o2.log_prob.cpu(), atol=1e-2)

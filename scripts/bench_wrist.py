"""Wrist diffusion speed and sampler agreement (issue 13 item 7; numbers in the module's model card / README).

    python scripts/bench_wrist.py [--model RUN] [--data DATA --scene SCENE_RUN|random] [--views 4] [--threads 2]

* time of 1,024 seeds -> top-5 with the fast sampler and with the reference ODE (200 steps; closed-form exact
  trace, and one step of the autograd trace x 200 to estimate the official formulation);
* top-5 agreement of fast vs ODE from the same noise (mean overlap of the per-view top-5 seed sets), the
  Spearman correlation of their log p, and, as the floor of what "agreement" can mean, the ODE against itself
  with other noise. With ``--data``, seeds are 1,024 random object points of each view (features from the
  scene network, graspness from the view's label); without, random features and graspness 0;
* training throughput of the wrist heads alone (forward + backward of ``loss`` on 8 x 64 grasps).
"""

import argparse
import json
import time

import torch

from cadgrasp.models.wrist_diffusion import WristDiffusion, WristDiffusionConfig, top_k_indices


def _best(fn, repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _views(args, model: WristDiffusion):
    """[(features (S, C), seed points (S, 3), graspness (S,))] per view."""
    C, S = model.config.feature_dim, args.seeds
    if args.data is None:
        g = torch.Generator().manual_seed(0)
        return [
            (torch.randn(S, C, generator=g), torch.rand(S, 3, generator=g) * 0.2, torch.zeros(S))
            for _ in range(args.views)
        ]
    from cadgrasp.data.datasets import GraspPoseConfig, GraspPoseDataset, ViewCloudConfig
    from cadgrasp.models.scene_net import SceneNet, SceneNetConfig

    if args.scene == "random":
        torch.manual_seed(0)
        scene = SceneNet(SceneNetConfig(width=16, depth=4, feature_dim=C)).eval()
    else:
        scene = SceneNet.from_pretrained(args.scene)
    ds = GraspPoseDataset(args.data, GraspPoseConfig(ViewCloudConfig(n_points=20_000, augment=False)))
    out = []
    g = torch.Generator().manual_seed(1)
    for i in torch.linspace(0, len(ds) - 1, args.views).long().tolist():
        s = ds.sample(i)
        with torch.no_grad():
            o = scene(s["points"][None], s["pixel_index"][None], tuple(s["image_hw"].tolist()))
        obj = torch.nonzero(s["objectness"] == 1).flatten()
        idx = obj[torch.randint(len(obj), (S,), generator=g)]
        out.append((o.features[0, idx], s["points"][idx], s["graspness"][idx]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", help="a wrist_diffusion model folder (default: randomly initialised cpu config)")
    ap.add_argument("--data", help="a dataset folder with views, graspness and grasps (seeds from its views)")
    ap.add_argument("--scene", default="random", help="scene-net folder for --data, or 'random'")
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--seeds", type=int, default=1024)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--skip-ode-timing", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = WristDiffusion.from_pretrained(args.model) if args.model else WristDiffusion(WristDiffusionConfig()).eval()
    views = _views(args, model)
    f, p, gr = views[0]
    res: dict = {"threads": args.threads, "seeds": args.seeds, "fast_steps": model.config.fast_steps}

    def fast():
        model.top_k(model.sample_fast(f, p, gr, generator=torch.Generator().manual_seed(0)))

    res["fast_top5_s"] = _best(fast, args.repeat)
    if not args.skip_ode_timing:
        t0 = time.perf_counter()
        model.top_k(model.sample_ode(f, p, gr, generator=torch.Generator().manual_seed(0), trace="closed_form"))
        res["ode200_closed_form_top5_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        model.sample_ode(f, p, gr, steps=1, generator=torch.Generator().manual_seed(0), trace="autograd")
        res["ode200_autograd_estimate_s"] = 200 * (time.perf_counter() - t0)

    rank = lambda v: v.argsort().argsort().double()  # noqa: E731
    agree: dict[str, list[float]] = {"fast_vs_ode": [], "ode_vs_ode_other_noise": [], "fast_vs_ode_logp_only": []}
    spear = []
    for f, p, gr in views:
        o = model.sample_ode(f, p, gr, generator=torch.Generator().manual_seed(0), trace="closed_form")
        q = model.sample_fast(f, p, gr, generator=torch.Generator().manual_seed(0))
        o2 = model.sample_ode(f, p, gr, generator=torch.Generator().manual_seed(1), trace="closed_form")

        def overlap(a, b):
            return len(set(top_k_indices(a[None], 5)[0].tolist()) & set(top_k_indices(b[None], 5)[0].tolist())) / 5

        agree["fast_vs_ode"].append(overlap(o.score, q.score))
        agree["ode_vs_ode_other_noise"].append(overlap(o.score, o2.score))
        agree["fast_vs_ode_logp_only"].append(overlap(o.log_prob, q.log_prob))
        spear.append(float(torch.corrcoef(torch.stack([rank(o.log_prob), rank(q.log_prob)]))[0, 1]))
    res["top5_agreement"] = {k: sum(v) / len(v) for k, v in agree.items()}
    res["spearman_logp_fast_vs_ode"] = sum(spear) / len(spear)

    model.train()
    C, J = model.config.feature_dim, model.config.num_joints
    B = 8 * 64
    batch = (torch.randn(B, C), torch.rand(B, 3), torch.eye(3).expand(B, 3, 3), torch.rand(B, 3), torch.rand(B, J))

    def step():
        model.zero_grad()
        model.loss(*batch)["loss"].backward()

    res["wrist_heads_train_grasps_per_s"] = B / _best(step, args.repeat)
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()

"""Offline benchmark of the stage-1 models: ``cadgrasp bench models DATA``, each metric beside its non-learned
baseline on the same views, with the samplers, steps and time per item.

Every view of DATA (or ``max_views`` of them, evenly spread over the sorted views) is sampled once, without
augmentation, at epoch 0 (``ViewCloudDataset`` / ``GraspPoseDataset`` / ``IBSGridDataset`` with the bench
seed), so a run is deterministic. The metrics are the functions of :mod:`cadgrasp.bench.model_metrics`:

* **scene network** (``--scene-weights``): objectness accuracy over the cloud points (baseline: the RANSAC
  table plane); graspness Spearman over the ground-truth object points of each view, then the mean over the
  views whose label is not constant (baseline: random scores).
* **wrist diffusion** (``--wrist-weights``): recall@k. The wrist model is run on the scene network it was
  trained with (the ``data`` record in its config extra: a run folder, the shipped default, or the seeded
  random network of the ``ci`` preset); seeds are that network's official seed rule (``select_seeds``),
  one pose per seed by ``--wrist-sampler``, ranked by the model's score (log p + 5 graspness). A sample is
  (position = its seed point, rotation = the sampled ``R_camera_ibs``); a view counts when one of its top k
  lies within 2 cm and 15 deg of a ground-truth grasp of the view (grasps of the scene whose grasp point is
  within the dataset's 6 mm assignment radius of the view's cloud). Views without such a grasp are left
  out. Baseline: k seeds drawn uniformly on the ground-truth object points, camera-ray frames.
* **IBS diffusion** (``--ibs-weights``): per visible IBS of a view (up to ``ibs_per_view``, the dataset's
  draw), voxel IoU of the occupancy and 1-voxel-tolerance F1 of the thumb and other-finger contacts. Ground
  truth and samples are decoded alike: occupancy ch0 > 0, other finger 0.5 < ch1 < 1.5, thumb ch1 > 1.5.
  Baselines from training IBS (``--train``, default the ``data_dir`` in the IBS model's config extra): the
  per-voxel majority of the training grids and the training IBS whose condition grid overlaps most; the
  stronger of the two is the metric's ``baseline``, both are listed.

A missing model (``none``, or no shipped default) leaves its metrics with ``"model": null`` and a ``note``;
the baselines still run. Timing (per view for the scene network and wrist sampling, per IBS for the IBS
model, batched per view) comes after one untimed warm-up call, on ``device``, with ``threads`` torch threads.
"""

import dataclasses
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from scipy.spatial import cKDTree

from cadgrasp.bench import model_metrics as mm
from cadgrasp.bench.device import device_info
from cadgrasp.bench.inputs import dataset_layout
from cadgrasp.configs import config_from_dict
from cadgrasp.data.datasets import (
    DatasetError,
    GraspPoseConfig,
    GraspPoseDataset,
    IBSGridConfig,
    IBSGridDataset,
    ViewCloudConfig,
    ViewCloudDataset,
)
from cadgrasp.errors import ConfigError, InputError
from cadgrasp.geometry.sampling import evenly_spaced_indices
from cadgrasp.geometry.transforms import transform_points
from cadgrasp.ibs.encoding import decode_channels
from cadgrasp.models.loading import model_folder, trained_points
from cadgrasp.models.pretrained import (
    MissingWeightsError,
    PretrainedModel,
    default_weights_dir,
    has_default,
    load_default,
    read_model_config,
)
from cadgrasp.seeds import derive_seed
from cadgrasp.threads import torch_threads

KINDS = ("scene_net", "wrist_diffusion", "ibs_diffusion")
FLAGS = {"scene_net": "--scene-weights", "wrist_diffusion": "--wrist-weights", "ibs_diffusion": "--ibs-weights"}
THREADS_ENV = "CADGRASP_THREADS"
"""Environment variable giving the torch thread count when ``threads`` is None (unset: torch's own)."""


@dataclass(frozen=True)
class ModelsBenchConfig:
    """Settings of ``cadgrasp bench models``."""

    scene_weights: str | None = "default"
    """Scene network: a model folder (``cadgrasp train scene`` run), ``default`` (shipped weights) or none."""
    wrist_weights: str | None = "default"
    """Wrist diffusion: a model folder, ``default`` or none (its scene network is the one it was trained on)."""
    ibs_weights: str | None = "default"
    """IBS diffusion: a model folder, ``default`` or none."""
    train: Path | None = None
    """Training data of the IBS baselines (None: the ``data_dir`` recorded in the IBS model's config extra)."""
    max_views: int | None = None
    """Evaluate at most this many views, evenly spread over DATA's sorted views (None: all)."""
    seed: int = 0
    """Seed of the clouds, seeds, samples and baselines (the same seed gives the same report)."""
    device: str = "cpu"
    """torch device of the models."""
    wrist_sampler: Literal["fast", "ode"] = "fast"
    """``fast`` (few-step DPM-Solver++ with likelihood) or ``ode`` (the official 200-step probability-flow ODE,
    exact trace in closed form)."""
    ibs_sampler: Literal["auto", "fast", "ancestral", "template"] = "auto"
    """``auto`` (``template`` for a model with a hand prior, else ``fast``), ``fast`` (few-step from noise),
    ``ancestral`` (the official 50 steps from noise) or ``template`` (SDEdit from the template bisector, a model
    with a hand prior)."""
    ibs_occupancy_budget: int | None = None
    """Surface voxels the IBS projection keeps (``IBSDiffusion.sample``; None = the official sign rule)."""
    k: tuple[int, ...] = (1, 5)
    """Wrist recall@k for each k."""
    n_points: int | None = None
    """Cloud points per view (None: the scene model's training ``n_points``, else 20,000)."""
    n_seeds: int = 1024
    """Seeds per view for the wrist model (official 1,024)."""
    ibs_per_view: int = 5
    """Visible IBS evaluated per view (CADGrasp generates 5 per view); fewer when a view has fewer."""
    ibs_points: int | None = None
    """Cloud points voxelized into each IBS condition grid (None: the IBS model's training ``n_points``, else
    the official single-view 40,000)."""
    max_train_ibs: int = 1000
    """Training IBS the baselines draw from (held in memory as 40^3 grids: ~64 kB each)."""
    threads: int | None = None
    """torch intra-op threads (None: $CADGRASP_THREADS, else torch's setting)."""

    def __post_init__(self) -> None:
        own = "ModelsBenchConfig"

        def positive(name: str, optional: bool = False) -> None:
            v = getattr(self, name)
            if optional and v is None:
                return
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(own, name, v, "must be an integer >= 1" + (", or None" if optional else ""))

        for name in ("n_seeds", "ibs_per_view", "max_train_ibs"):
            positive(name)
        for name in ("max_views", "n_points", "ibs_points", "threads"):
            positive(name, optional=True)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ConfigError(own, "seed", self.seed, "must be an integer")
        if self.wrist_sampler not in ("fast", "ode"):
            raise ConfigError(own, "wrist_sampler", self.wrist_sampler, "use fast or ode")
        if self.ibs_sampler not in ("auto", "fast", "ancestral", "template"):
            raise ConfigError(own, "ibs_sampler", self.ibs_sampler, "use auto, fast, ancestral or template")
        k = tuple(self.k)
        if not k or any(isinstance(x, bool) or not isinstance(x, int) or x < 1 for x in k):
            raise ConfigError(own, "k", self.k, "must be one or more integers >= 1 (e.g. 1,5)")
        object.__setattr__(self, "k", tuple(sorted(set(k))))
        for name in ("scene_weights", "wrist_weights", "ibs_weights"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, str) or not v.strip()):
                raise ConfigError(own, name, v, "give a model folder, 'default' or none")
            if isinstance(v, str) and v.lower() == "none":
                object.__setattr__(self, name, None)
        if self.train is not None:
            object.__setattr__(self, "train", Path(self.train))


# ---------------------------------------------------------------------------------------------- models
@dataclass
class LoadedModel:
    """A model of one kind as the bench found it (``model`` None when missing, ``note`` says why)."""

    kind: str
    model: Any = None
    source: str | None = None
    sha256: str | None = None
    extra: dict = field(default_factory=dict)
    note: str | None = None

    def describe(self) -> dict:
        """JSON record: where the weights came from and what trained them (the preset labels ci weights)."""
        e = self.extra
        return {
            "source": self.source,
            "available": self.model is not None,
            "preset": e.get("preset"),
            "steps": e.get("steps"),
            "trained_on": e.get("data_dir"),
            "label": self.label(),
            "note": self.note,
        }

    def label(self) -> str:
        if self.model is None:
            return "missing"
        if "preset" not in self.extra:
            return "no training record (config extra names no preset)"
        return f"preset {self.extra['preset']}, {self.extra.get('steps')} steps"


def load_model(kind: str, spec: str | None, device: str) -> LoadedModel:
    """The model of ``kind`` named by ``spec`` (folder, ``default`` or None). A missing default is a note; a
    folder that does not exist or holds another kind is an error naming the flag."""
    flag = FLAGS[kind]
    if spec is None:
        return LoadedModel(kind, note=f"no {kind} model given ({flag} none): baseline only")
    if spec == "default":
        if not has_default(kind):
            try:
                load_default(kind, device)  # raises the message naming how to train them
            except MissingWeightsError as exc:
                return LoadedModel(kind, note=f"{exc}; baseline only (or pass {flag} RUN)")
        folder = default_weights_dir(kind)
    else:
        try:
            folder = model_folder(spec, flag, kind)
        except MissingWeightsError as exc:
            raise InputError(str(exc)) from None
    meta = read_model_config(folder)
    if meta["kind"] != kind:
        raise InputError(f"{flag} {spec}: holds a {meta['kind']} model, not a {kind}; pass a {kind} run folder")
    model = PretrainedModel.from_pretrained(folder, device)
    return LoadedModel(kind, model, str(spec), meta["sha256"], dict(meta["extra"]))


def wrist_scene_net(wrist: LoadedModel, scene: LoadedModel, device: str) -> tuple[Any, str]:
    """The scene network the wrist model was trained on (its config extra's ``data`` record), and a label;
    without a record, the bench's scene network."""
    data = wrist.extra.get("data")
    if not isinstance(data, dict) or ("scene_weights" not in data and "random_scene" not in data):
        if scene.model is None:
            raise InputError(
                f"the wrist model ({wrist.source}) records no scene network it was trained on and no scene network "
                "is loaded: pass --scene-weights RUN (the one its features came from)"
            )
        return scene.model, f"the bench's scene network ({scene.source}; the wrist model records none)"
    from cadgrasp.training.wrist_task import WristDataConfig, load_scene_net

    cfg = config_from_dict(WristDataConfig, data, source=f"{wrist.source} config extra 'data'")
    if cfg.scene_weights is not None and scene.model is not None and cfg.scene_weights == scene.source:
        return scene.model, f"{cfg.scene_weights} (the bench's scene network)"
    if cfg.scene_weights is not None and cfg.scene_weights != "scene_net" and not Path(cfg.scene_weights).exists():
        raise InputError(
            f"the wrist model ({wrist.source}) was trained on the scene network {cfg.scene_weights}, which is not "
            "there; run the bench where that run folder exists"
        )
    net = load_scene_net(cfg).to(device)
    label = cfg.scene_weights or f"random init (seed {cfg.random_scene_seed}, {cfg.random_scene})"
    return net, label


# ---------------------------------------------------------------------------------------------- helpers
def _metric(model: float | None, baseline: float | None, baseline_name: str, n: int, **extra: Any) -> dict:
    def clean(v: float | None) -> float | None:
        return None if v is None or not np.isfinite(v) else float(v)

    return {
        "model": clean(model),
        "baseline": clean(baseline),
        "higher_is_better": True,
        "baseline_name": baseline_name,
        "n": int(n),
        **{k: v for k, v in extra.items() if v is not None},
    }


def _nanmean(values: list[float]) -> float | None:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    return float(v.mean()) if len(v) else None


SPEED_TARGETS_S = {"scene_net_s_per_view": 0.3, "wrist_s_per_view": 0.5, "ibs_s_per_item": 0.3}
"""The speed targets [s] (2 CPU cores): scene network per view, wrist sampling of 1,024 seeds to top 5 per
view (fast sampler), one IBS with the fast default sampler."""


def speed_targets(timing: dict) -> dict:
    """Each measured time of ``timing`` beside its target of :data:`SPEED_TARGETS_S`: ``{"s", "target_s", "met"}``
    (``met`` None where the time was not measured)."""
    out = {}
    for name, target in SPEED_TARGETS_S.items():
        s = timing.get(name)
        out[name] = {"s": s, "target_s": target, "met": None if s is None else bool(s <= target)}
    return out


def fitted_height(points_camera: np.ndarray) -> np.ndarray:
    """(N,) float32 [m]: each point's height above the table plane fitted to the camera-frame cloud (N, 3) by
    :func:`cadgrasp.camera.plane.fit_table_plane`, the plane ``cadgrasp predict`` uses without a table pose."""
    from cadgrasp.camera.plane import fit_table_plane

    p = np.asarray(points_camera, dtype=np.float64)
    return transform_points(fit_table_plane(p).T_table_camera, p)[:, 2].astype(np.float32)


def _timed(device: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[Any, float]:
    """fn(*args, **kwargs) and its wall time [s] (the device synchronised on both sides)."""
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return out, time.perf_counter() - t0


def pick_views(n: int, max_views: int | None) -> np.ndarray:
    """Indices of the evaluated views: all, or ``max_views`` evenly spread (so several scenes are covered)."""
    return evenly_spaced_indices(n, max_views)


def _record(m: LoadedModel) -> dict:
    """A loaded model's training record (config.json ``extra``); empty without a model."""
    return m.extra if m.model is not None else {}


def _threads(cfg: ModelsBenchConfig) -> int | None:
    if cfg.threads is not None:
        return cfg.threads
    env = os.environ.get(THREADS_ENV)
    if env is None or env == "":
        return None
    try:
        n = int(env)
    except ValueError:
        n = 0
    if n < 1:
        raise InputError(f"${THREADS_ENV} = {env!r}: must be an integer >= 1 (torch threads); unset it or fix it")
    return n


# ---------------------------------------------------------------------------------------------- sections
def _scene_and_wrist(
    root: Path, cfg: ModelsBenchConfig, scene: LoadedModel, wrist: LoadedModel, n_points: int
) -> tuple[dict, dict, list, dict]:
    """Metrics and timing of the scene network and the wrist model; also the evaluated (scene, view) list."""
    cloud = ViewCloudConfig(n_points=n_points, augment=False, seed=cfg.seed)
    wrist_note, radius = None, GraspPoseConfig().radius_m
    layout = dataset_layout(root)
    if any(layout.find_grasps(s) is not None for s in layout.scene_names()):
        ds: ViewCloudDataset = GraspPoseDataset(root, GraspPoseConfig(cloud=cloud))
    else:
        ds = ViewCloudDataset(root, cloud)
        wrist_note = (
            f"{root} holds no grasps (grasps/<scene>.npz): no wrist ground truth; make them with `cadgrasp synth DIR`"
        )
    views = pick_views(len(ds), cfg.max_views)
    dev = cfg.device
    wnet, wnet_label = (None, None)
    if wrist.model is not None and wrist_note is None:
        wnet, wnet_label = wrist_scene_net(wrist, scene, dev)
        if wnet.feature_dim != wrist.model.config.feature_dim:
            raise InputError(
                f"{FLAGS['wrist_diffusion']} {wrist.source}: takes {wrist.model.config.feature_dim}-d features but its "
                f"scene network ({wnet_label}) gives {wnet.feature_dim}-d; pass the matching pair"
            )
    kmax = max(cfg.k)
    steps = None
    if wrist.model is not None:
        wc = wrist.model.config
        steps = wc.fast_steps if cfg.wrist_sampler == "fast" else wc.ode_steps
    acc_m, acc_b, rho_m, rho_b = [], [], [], []
    hits_m, hits_b, ax_m, ax_b = [], [], [], []
    t_scene, t_seeds, t_wrist = [], [], []
    evaluated = []
    nets = [m for m in (scene.model, wnet) if m is not None]
    needs_height = any(getattr(m.config, "height_head", False) for m in nets)
    for n_done, i in enumerate(views):
        arrays, ctx = ds.sample_arrays(int(i), 0)
        item = ctx["item"]
        evaluated.append((item.scene, item.view))
        pts = arrays["points"]
        obj = arrays["objectness"].astype(bool)
        g_gt = arrays["graspness"]
        rng = np.random.default_rng(derive_seed(cfg.seed, item.scene, "bench_models_baseline", item.view))
        acc_b.append(mm.objectness_accuracy(mm.plane_objectness(pts, rng), obj))
        rho_b.append(mm.spearman(mm.random_graspness(int(obj.sum()), rng), g_gt[obj]) if obj.sum() > 1 else np.nan)
        p_t = torch.from_numpy(pts).to(dev)[None]
        pix = torch.from_numpy(arrays["pixel_index"]).to(dev)[None]
        hw = tuple(int(x) for x in arrays["image_hw"])
        # heights above the table as `cadgrasp predict` gets them without a table pose: from the plane it fits
        # to the cloud (no ground truth, as the RANSAC baseline), for a scene network with a height head
        height = {"height": torch.from_numpy(fitted_height(pts)).to(dev)[None]} if needs_height else {}
        outs = {}
        if scene.model is not None:
            with torch.no_grad():
                if n_done == 0:
                    scene.model(p_t, pix, hw, **height)  # warm-up: allocator and kernels, not timed
                out, dt = _timed(dev, scene.model, p_t, pix, hw, **height)
            t_scene.append(dt)
            outs[id(scene.model)] = out
            o = out.for_view(0)
            acc_m.append(mm.objectness_accuracy((o.objectness_logits.argmax(-1) == 1).cpu().numpy(), obj))
            g_pred = o.graspness.float().cpu().numpy()
            rho_m.append(mm.spearman(g_pred[obj], g_gt[obj]) if obj.sum() > 1 else np.nan)
        if wrist_note is not None:
            continue
        # ground truth: the scene's grasps whose grasp point the view's cloud sees (the dataset's radius)
        sg = ds.scene_grasps(item.scene)
        if sg is None:
            continue
        T = ctx["T_camera_table"]  # table -> camera (no augmentation: camera' = camera)
        p_gt = sg.point @ T[:3, :3].T + T[:3, 3]
        d, _ = cKDTree(ctx["points_camera"]).query(p_gt, distance_upper_bound=radius)
        seen = np.isfinite(d)
        if not seen.any():
            continue
        p_gt, R_gt = p_gt[seen], T[:3, :3] @ sg.R_table_ibs[seen]
        cand = np.flatnonzero(obj)
        if len(cand):
            s = cand[rng.integers(len(cand), size=kmax)]
            R_b = mm.camera_ray_frames(pts[s], rng)
            hits_b.append(mm.wrist_hits(pts[s], R_b, p_gt, R_gt))
            ax_b.append(mm.wrist_hits(pts[s], R_b, p_gt, R_gt, approach_only=True))
        else:
            hits_b.append(np.zeros(kmax, bool))
            ax_b.append(np.zeros(kmax, bool))
        if wnet is None:
            continue
        with torch.no_grad():
            if id(wnet) not in outs:
                outs[id(wnet)] = wnet(p_t, pix, hw, **height)
            o = outs[id(wnet)].for_view(0)
            from cadgrasp.models.scene_seeds import inference_graspness, select_seeds

            seed_i = derive_seed(cfg.seed, item.scene, "bench_models_wrist", item.view)
            idx, dt_s = _timed(dev, select_seeds, p_t[0], o, cfg.n_seeds, seed=seed_i % 2**32)
            t_seeds.append(dt_s)
            run = _wrist_runner(wrist.model, cfg, o, p_t[0], idx, inference_graspness(o))
            if not t_wrist:
                run(seed_i)  # warm-up
            top, dt = _timed(dev, run, seed_i)
            t_wrist.append(dt)
        p_top, R_top = p_t[0][idx][top.index].cpu().numpy().astype(float), top.R.cpu().numpy().astype(float)
        hits_m.append(mm.wrist_hits(p_top, R_top, p_gt, R_gt))
        ax_m.append(mm.wrist_hits(p_top, R_top, p_gt, R_gt, approach_only=True))
    n = len(views)
    metrics = {}
    scene_note = scene.note
    metrics["objectness_accuracy"] = _metric(
        _nanmean(acc_m) if scene.model is not None else None, _nanmean(acc_b), "ransac_table_plane", n, note=scene_note
    )
    n_rho = int(np.sum(np.isfinite(rho_b)))
    metrics["graspness_spearman"] = _metric(
        _nanmean(rho_m) if scene.model is not None else None,
        _nanmean(rho_b),
        "random_scores",
        n_rho,
        note=scene_note,
        over="ground-truth object points of each view, mean over views with a non-constant label",
    )
    w_note = wrist_note or wrist.note
    recalls = (
        ("wrist_recall", hits_m, hits_b, {"max_angle_deg": 15.0}),
        (
            "wrist_approach_recall",
            ax_m,
            ax_b,
            {
                "max_approach_angle_deg": 15.0,
                "diagnostic": "wrist recall with the roll about the approach axis free (not an issue-13 metric)",
            },
        ),
    )
    for name, h_m, h_b, extra in recalls:
        for k in cfg.k:
            metrics[f"{name}@{k}"] = _metric(
                mm.recall_at_k(h_m, k) if h_m else None,
                mm.recall_at_k(h_b, k) if h_b else None,
                "random_object_seeds_camera_ray_frames",
                len(h_b),
                note=w_note,
                max_distance_m=0.02,
                **extra,
            )
    timing = {
        "scene_net_s_per_view": _nanmean(t_scene),
        "seed_selection_s_per_view": _nanmean(t_seeds),
        "wrist_s_per_view": _nanmean(t_wrist),
        "wrist_sampler": cfg.wrist_sampler,
        "wrist_steps": steps,
    }
    info = {"n_views": n, "wrist_scene_net": wnet_label}
    return metrics, timing, evaluated, info


@dataclass
class _Top:
    index: torch.Tensor
    """(K,) rows of the seed list, best first."""
    R: torch.Tensor
    """(K, 3, 3) sampled R_camera_ibs."""


def _wrist_runner(model: Any, cfg: ModelsBenchConfig, out: Any, points: torch.Tensor, idx: torch.Tensor, g: Any):
    """A call (seed) -> top-k of one view: gather the seed features, sample one pose per seed, rank by score."""
    kmax = max(cfg.k)

    def run(seed: int) -> _Top:
        gen = torch.Generator().manual_seed(seed % 2**63)
        f, sp, gs = out.features[idx].float(), points[idx], g[idx].float()
        if cfg.wrist_sampler == "fast":
            s = model.sample_fast(f, sp, graspness=gs, generator=gen)
        else:
            s = model.sample_ode(f, sp, graspness=gs, generator=gen, trace="closed_form")
        top = torch.topk(s.score, min(kmax, len(s)), sorted=True).indices
        return _Top(top, s.R_camera_ibs[top])

    return run


def _training_ibs(train: Path, cfg: ModelsBenchConfig, resolution: int | None) -> dict:
    """Up to ``max_train_ibs`` training IBS: decoded targets and condition grids (bool), plus their count."""
    ds = IBSGridDataset(train, IBSGridConfig(n_points=cfg.ibs_points, seed=cfg.seed))
    if resolution is not None and ds.grid.resolution != resolution:
        raise InputError(
            f"--train {train}: IBS labels on a {ds.grid.resolution}^3 grid, the model's is {resolution}^3; "
            "pass training data labelled on the model's grid"
        )
    order = np.random.default_rng(derive_seed(cfg.seed, "bench_models_train_ibs")).permutation(len(ds))
    occ, oth, thu, cond, seen = [], [], [], [], set()
    for i in order:
        s = ds.sample(int(i), 0)
        for j, ibs_index in enumerate(s["ibs_index"].tolist()):
            key = (ds.items[int(i)].scene, ds.items[int(i)].view, ibs_index)
            if key in seen:  # drawn twice for a view with few IBS (from another view it is another sample)
                continue
            seen.add(key)
            o, a, t = decode_channels(s["target"][j : j + 1].numpy())
            occ.append(o[0])
            oth.append(a[0])
            thu.append(t[0])
            cond.append(s["condition"][j, 0].numpy() > 0.5)
            if len(occ) >= cfg.max_train_ibs:
                break
        if len(occ) >= cfg.max_train_ibs:
            break
    occ, oth, thu, cond = (np.stack(x) for x in (occ, oth, thu, cond))
    mean = tuple(mm.mean_grid(x) for x in (occ, oth, thu))
    return {"occ": occ, "other": oth, "thumb": thu, "cond": cond, "mean": mean, "n": len(occ)}


def _ibs_section(
    root: Path, cfg: ModelsBenchConfig, ibs: LoadedModel, evaluated: list[tuple[str, int]]
) -> tuple[dict, dict, dict]:
    """IBS metrics (model and the two baselines), timing, and the training data used."""
    dev = cfg.device
    model = ibs.model
    names = ("ibs_voxel_iou", "ibs_thumb_contact_f1", "ibs_other_contact_f1")
    steps, sampler = None, cfg.ibs_sampler
    if model is not None:
        sampler = model.default_sampler if sampler == "auto" else sampler
        steps = model.sampler_steps(sampler)
    timing = {
        "ibs_s_per_item": None,
        "ibs_sampler": sampler,
        "ibs_steps": steps,
        "ibs_occupancy_budget": cfg.ibs_occupancy_budget,
    }

    def empty(note: str) -> tuple[dict, dict, dict]:
        full = note if ibs.note is None else f"{ibs.note}; {note}"
        return (
            {m: _metric(None, None, "best_of_mean_and_nearest_training_ibs", 0, note=full) for m in names},
            timing,
            {},
        )

    train = cfg.train
    if train is None:
        train_dir = ibs.extra.get("data_dir")
        if model is None:
            return empty("no --train given, so no baseline either: pass --train DATA_TRAIN")
        if not train_dir or not Path(train_dir).is_dir():
            got = f" (it names {train_dir}, not there)" if train_dir else ""
            raise InputError(
                f"the IBS baselines need training IBS: the IBS model's config extra names no training data{got}; "
                "pass --train DATA_TRAIN"
            )
        train = Path(train_dir)
    try:
        ds = IBSGridDataset(root, IBSGridConfig(n_points=cfg.ibs_points, ibs_per_item=cfg.ibs_per_view, seed=cfg.seed))
    except DatasetError as exc:
        return empty(f"DATA has no IBS to compare with: {exc}")
    keep = set(evaluated)
    items = [i for i, it in enumerate(ds.items) if (it.scene, it.view) in keep]
    if not items:
        return empty("none of the evaluated views has a visible IBS")
    resolution = model.config.resolution if model is not None else None
    if resolution is not None and ds.grid.resolution != resolution:
        raise InputError(
            f"{FLAGS['ibs_diffusion']} {ibs.source}: a {resolution}^3 model, but DATA's IBS labels are on a "
            f"{ds.grid.resolution}^3 grid; pass a model trained on labels of this grid"
        )
    tr = _training_ibs(dataset_layout(train).root, cfg, ds.grid.resolution)
    scores = {m: {"model": [], "mean": [], "nearest": []} for m in names}
    times, count = [], 0

    def score(bucket: str, occ, oth, thu, g_occ, g_oth, g_thu) -> None:
        scores["ibs_voxel_iou"][bucket].append(mm.voxel_iou(occ, g_occ))
        scores["ibs_thumb_contact_f1"][bucket].append(mm.contact_f1(thu, g_thu, tolerance=1))
        scores["ibs_other_contact_f1"][bucket].append(mm.contact_f1(oth, g_oth, tolerance=1))

    for i in items:
        s = ds.sample(i, 0)
        _, first = np.unique(s["ibs_index"].numpy(), return_index=True)
        first = np.sort(first)  # each visible IBS once (the draw repeats them when the view has few)
        target, cond = s["target"][first], s["condition"][first]
        g_occ, g_oth, g_thu = decode_channels(target.numpy())
        c_bool = cond[:, 0].numpy() > 0.5
        for j in range(len(first)):
            score("mean", *tr["mean"], g_occ[j], g_oth[j], g_thu[j])
            n = mm.nearest_by_condition(c_bool[j], tr["cond"])
            score("nearest", tr["occ"][n], tr["other"][n], tr["thumb"][n], g_occ[j], g_oth[j], g_thu[j])
        if model is None:
            continue
        item = ds.items[i]
        seed_i = derive_seed(cfg.seed, item.scene, "bench_models_ibs", item.view)
        c_dev = cond.to(dev)

        def run(seed_i: int = seed_i, c_dev: torch.Tensor = c_dev) -> torch.Tensor:
            gen = torch.Generator(device=c_dev.device).manual_seed(seed_i % 2**63)
            return model.sample(c_dev, sampler=sampler, generator=gen, occupancy_budget=cfg.ibs_occupancy_budget)

        if not times:
            run()  # warm-up
        x0, dt = _timed(dev, run)
        times.append(dt)
        count += len(first)
        p_occ, p_oth, p_thu = decode_channels(x0.float().cpu().numpy())
        for j in range(len(first)):
            score("model", p_occ[j], p_oth[j], p_thu[j], g_occ[j], g_oth[j], g_thu[j])
    n_ibs = len(scores["ibs_voxel_iou"]["mean"])
    metrics = {}
    for m in names:
        b = {"mean_training_ibs": _nanmean(scores[m]["mean"]), "nearest_training_ibs": _nanmean(scores[m]["nearest"])}
        best = max(b, key=lambda k: -np.inf if b[k] is None else b[k])
        metrics[m] = _metric(
            _nanmean(scores[m]["model"]) if model is not None else None,
            b[best],
            best,
            n_ibs,
            baselines=b,
            note=ibs.note,
            tolerance_voxels=None if m == "ibs_voxel_iou" else 1,
        )
    if times:
        timing["ibs_s_per_item"] = float(sum(times) / count)
    return metrics, timing, {"train": str(train), "train_ibs": tr["n"]}


# ---------------------------------------------------------------------------------------------- entry point
def bench_models(data: str | Path, config: ModelsBenchConfig | None = None) -> dict:
    """The offline stage-1 benchmark on the views of ``data`` (module docstring); a JSON-able dict."""
    c = config or ModelsBenchConfig()
    root = dataset_layout(data).root
    if c.train is not None:
        dataset_layout(c.train)  # checked before any work
    with torch_threads(_threads(c)):
        loaded = {kind: load_model(kind, getattr(c, f"{kind.split('_')[0]}_weights"), c.device) for kind in KINDS}
        scene = loaded["scene_net"]
        n_points = trained_points(_record(scene), c.n_points, ViewCloudConfig().n_points)
        ibs_points = trained_points(_record(loaded["ibs_diffusion"]), c.ibs_points, IBSGridConfig().n_points)
        c = dataclasses.replace(c, ibs_points=ibs_points)
        metrics, timing, evaluated, info = _scene_and_wrist(root, c, scene, loaded["wrist_diffusion"], n_points)
        ibs_metrics, ibs_timing, ibs_info = _ibs_section(root, c, loaded["ibs_diffusion"], evaluated)
        metrics |= ibs_metrics
        timing |= ibs_timing
        train = ibs_info.get("train")
        config = {
            "data": str(root),
            **{
                k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v)
                for k, v in dataclasses.asdict(c).items()
            },
            "n_points": n_points,
            "ibs_points": ibs_points,
            "train": train,
            "train_ibs": ibs_info.get("train_ibs"),
            "in_sample": train is not None and Path(train).resolve() == root.resolve(),
            "wrist_scene_net": info["wrist_scene_net"],
            "wrist_trace": "closed_form" if c.wrist_sampler == "ode" else "trapezoid (exact divergence)",
            "augmentation": False,
            "epoch": 0,
            "models": {k: m.describe() for k, m in loaded.items()},
        }
        return {
            "config": config,
            "device": device_info(c.device),
            "metrics": metrics,
            "timing": {**timing, "targets": speed_targets(timing)},
            "n_views": info["n_views"],
            "weights": {k: m.sha256 for k, m in loaded.items()},
        }


__all__ = [
    "SPEED_TARGETS_S",
    "ModelsBenchConfig",
    "bench_models",
    "load_model",
    "pick_views",
    "speed_targets",
]

"""Scene network (cadgrasp.models.scene_net) and its seeds (scene_seeds) on a tiny box dataset and on synthetic
outputs: shapes, the range image, the official losses, a tiny-set overfit, gradients, save/load, seed rules."""

import shutil
import time
from dataclasses import replace

import numpy as np
import pytest
import torch

from cadgrasp.data.datasets import ViewCloudConfig, ViewCloudDataset
from cadgrasp.data.graspness import compute_dataset_graspness
from cadgrasp.errors import ConfigError, InputError
from cadgrasp.examples import BOX_SCENE
from cadgrasp.geometry.sampling import farthest_point_indices
from cadgrasp.models.pretrained import PretrainedModel
from cadgrasp.models.scene_net import SceneNet, SceneNetConfig, SceneNetOutput, grid_size
from cadgrasp.models.scene_seeds import (
    LOG_CANDIDATE,
    LOG_FLOOR,
    candidate_mask,
    inference_graspness,
    select_seeds,
)
from cadgrasp.threads import torch_threads
from cadgrasp.training import TASKS, train

N = 2000


def _slow_fps(points: np.ndarray, k: int, start: int) -> np.ndarray:
    """The obvious farthest-point sampling, a reference for the package's fast one."""
    out = [start]
    dist = np.full(len(points), np.inf)
    for _ in range(k - 1):
        dist = np.minimum(dist, ((points - points[out[-1]]) ** 2).sum(1))
        out.append(int(dist.argmax()))
    return np.array(out)


TINY = SceneNetConfig(width=8, depth=3, feature_dim=16, pixel_stride=2)


@pytest.fixture(scope="module")
def root(box_root):
    """The bundled box scene with its LEAP grasp turned by 0/90/180/270 deg (the box is square in x-y), 2 views."""
    return box_root


@pytest.fixture(scope="module")
def batch(root):
    ds = ViewCloudDataset(root, ViewCloudConfig(n_points=N))
    items = [ds.sample(i, epoch=0) for i in range(len(ds))]
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


def _forward(model, batch):
    return model(batch["points"], batch["pixel_index"], batch["image_hw"])


def test_dataset_gives_the_image_size(batch):
    assert batch["image_hw"].dtype == torch.int64 and batch["image_hw"].tolist() == [[120, 160], [120, 160]]


@pytest.mark.parametrize("gather", ["nearest", "bilinear"])
@pytest.mark.parametrize("norm", ["batch", "group", "none"])
def test_output_shapes(batch, gather, norm):
    model = SceneNet(SceneNetConfig(width=8, depth=2, feature_dim=24, gather=gather, norm=norm, groups=4)).eval()
    with torch.no_grad():
        out = _forward(model, batch)
    assert model.feature_dim == 24
    assert out.features.shape == (2, N, 24) and out.objectness_logits.shape == (2, N, 2)
    assert out.graspness.shape == (2, N)
    assert all(torch.isfinite(t).all() for t in (out.features, out.objectness_logits, out.graspness))
    one = out.for_view(1)
    assert one.features.shape == (N, 24) and torch.equal(one.graspness, out.graspness[1])


@pytest.mark.parametrize("gather", ["nearest", "bilinear"])
def test_heads_without_features_are_the_same_map(batch, gather):
    """Training's path (final conv composed with the heads, no C-channel grid) gives the heads of the full path."""
    torch.manual_seed(0)
    model = SceneNet(SceneNetConfig(width=8, depth=2, feature_dim=24, gather=gather)).eval()
    with torch.no_grad():
        full = _forward(model, batch)
        fast = model(batch["points"], batch["pixel_index"], batch["image_hw"], with_features=False)
    assert fast.features is None and fast.for_view(0).features is None
    assert torch.allclose(full.objectness_logits, fast.objectness_logits, atol=1e-5)
    assert torch.allclose(full.graspness, fast.graspness, atol=1e-5)


def test_range_image_is_the_mean_per_cell_and_points_take_their_cell(batch):
    model = SceneNet(SceneNetConfig(width=4, depth=2, feature_dim=8, pixel_stride=4))
    assert grid_size((120, 160), 4, 4) == (32, 40) and grid_size((121, 160), 4, 8) == (32, 40)
    pts = torch.tensor([[[0.0, 0.0, 1.0], [0.2, 0.0, 1.0], [0.0, 0.1, 0.5]]])
    pix = torch.tensor([[5 * 160 + 6, 6 * 160 + 7, 100 * 160 + 150]])  # first two share cell (1, 1)
    image, cell, offset = model.range_image(pts, pix, (120, 160))
    assert image.shape == (1, 4, 32, 40) and cell.tolist() == [[1 * 40 + 1, 1 * 40 + 1, 25 * 40 + 37]]
    centred = (pts[0] - pts[0].mean(0)) / 0.1
    assert torch.allclose(image[0, :3, 1, 1], centred[:2].mean(0)) and image[0, 3, 1, 1] == 1
    assert torch.allclose(image[0, :3, 25, 37], centred[2]) and image[0, 3].sum() == 2
    # offsets from the cell mean, in units of offset_scale_m (5 mm): +-0.1 m in x for the pair, 0 for the single
    assert torch.allclose(offset[0], torch.tensor([[-20.0, 0, 0], [20.0, 0, 0], [0, 0, 0]]), atol=1e-4)
    # with one pixel per cell, bilinear sampling at the pixel centre is the cell's own feature
    cfg = dict(width=4, depth=2, feature_dim=8, pixel_stride=1)
    a, b = SceneNet(SceneNetConfig(**cfg)).eval(), SceneNet(SceneNetConfig(**cfg, gather="bilinear")).eval()
    b.load_state_dict(a.state_dict())
    with torch.no_grad():
        fa, fb = _forward(a, batch).features, _forward(b, batch).features
    assert torch.allclose(fa, fb, atol=1e-5)


def test_bad_config_and_inputs_are_named():
    for kw, field in (
        (dict(norm="layer"), "norm"),
        (dict(norm="group", width=12, groups=8), "groups"),
        (dict(pixel_stride=0), "pixel_stride"),
        (dict(first_kernel=4), "first_kernel"),
        (dict(gather="cubic"), "gather"),
        (dict(coord_scale_m=0.0), "coord_scale_m"),
    ):
        with pytest.raises(ConfigError, match=f"SceneNetConfig.{field}"):
            SceneNetConfig(**kw)
    model = SceneNet(SceneNetConfig(width=4, depth=1, feature_dim=4))
    pts, pix = torch.zeros(1, 5, 3), torch.zeros(1, 5, dtype=torch.int64)
    with pytest.raises(InputError, match="pixel_index must lie in"):
        model(pts, pix + 100, (8, 8))
    with pytest.raises(InputError, match=r"\(B, N, 3\)"):
        model(pts[0], pix[0], (8, 8))
    with pytest.raises(InputError, match="int64"):
        model(pts, pix.int(), (8, 8))
    with pytest.raises(InputError, match="differs between the views"):
        model(pts.expand(2, 5, 3), pix.expand(2, 5), torch.tensor([[8, 8], [8, 9]]))


def test_losses_follow_the_official_formulas():
    torch.manual_seed(0)
    B, n = 3, 50
    out = SceneNetOutput(torch.zeros(B, n, 1), torch.randn(B, n, 2), torch.randn(B, n))
    obj = (torch.rand(B, n) > 0.5).long()
    target = torch.randn(B, n) * 3
    has = torch.tensor([1.0, 0.0, 1.0])
    losses = SceneNet(SceneNetConfig(width=4, depth=1, feature_dim=1)).loss(out, obj, target, has)
    ce = torch.nn.functional.cross_entropy(out.objectness_logits.reshape(-1, 2), obj.reshape(-1))
    assert torch.allclose(losses["loss_objectness"], ce, atol=1e-6)
    per_view = []
    for b in range(B):
        m = obj[b] == 1
        e = (out.graspness[b][m] - target[b][m]).abs()
        per_view.append(float(torch.where(e < 1, 0.5 * e**2, e - 0.5).sum() / m.sum()) * float(has[b]))
    assert np.isclose(float(losses["loss_graspness"]), np.mean(per_view), atol=1e-5)
    assert torch.allclose(losses["loss"], losses["loss_objectness"] + losses["loss_graspness"], atol=1e-6)
    # table points' graspness does not count; has_graspness = 0 drops a view's graspness term
    out.graspness[obj == 0] += 100.0
    again = SceneNet(SceneNetConfig(width=4, depth=1, feature_dim=1)).loss(out, obj, target, has)
    assert torch.allclose(again["loss_graspness"], losses["loss_graspness"], atol=1e-5)


def test_gradient_reaches_every_parameter(batch):
    torch.manual_seed(0)
    model = SceneNet(TINY).train()
    losses = model.loss(_forward(model, batch), batch["objectness"], batch["graspness"])
    losses["loss"].backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


def test_tiny_set_overfits(batch):
    """Loss on the 2 box views falls at least 10x in 30 Adam steps (measured: 6.0 -> 0.35 in 4 s at load 9 on 2
    cores). One thread: two spin-wait badly on a shared, loaded machine (10x slower steps there)."""
    torch.manual_seed(0)
    model = SceneNet(replace(TINY, pixel_stride=4)).train()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    t = time.perf_counter()
    history = []
    with torch_threads(1):
        for _ in range(30):
            out = model(batch["points"], batch["pixel_index"], batch["image_hw"], with_features=False)
            losses = model.loss(out, batch["objectness"], batch["graspness"])
            opt.zero_grad()
            losses["loss"].backward()
            opt.step()
            history.append(losses["loss"].item())
    assert time.perf_counter() - t < 15
    with torch.no_grad():  # batch statistics, as in training (30 steps leave BatchNorm's running ones behind)
        final = model.loss(_forward(model, batch), batch["objectness"], batch["graspness"])
    assert float(final["loss"]) < history[0] / 10, (history[0], float(final["loss"]))
    assert float(final["acc_objectness"]) > 0.9


def test_save_load_round_trip_gives_identical_outputs(batch, tmp_path):
    torch.manual_seed(0)
    model = SceneNet(TINY).train()
    _forward(model, batch)  # move the BatchNorm running statistics off their initial values
    model.eval()
    model.save_pretrained(tmp_path / "scene")
    loaded = SceneNet.from_pretrained(tmp_path / "scene").eval()
    assert loaded.config == model.config
    with torch.no_grad():
        a, b = _forward(model, batch), _forward(loaded, batch)
    for k in ("features", "objectness_logits", "graspness"):
        assert torch.equal(getattr(a, k), getattr(b, k)), k


def _synthetic(n=4000, graspable=None, seed=0):
    """Points in a 0.3 m cube, half of them predicted as objects; graspness above the candidate threshold on
    ``graspable`` object points (and on some table points, which must never be seeds)."""
    rng = np.random.default_rng(seed)
    points = torch.as_tensor(rng.uniform(-0.15, 0.15, (n, 3)), dtype=torch.float32)
    is_obj = torch.arange(n) % 2 == 0
    logits = torch.stack([(~is_obj).float(), is_obj.float()], -1)
    g = torch.full((n,), -6.0)
    g[1::2][:100] = 0.5  # table points with high graspness
    if graspable:
        g[0::2][:graspable] = torch.linspace(-4.0, 1.0, graspable)  # above log(1e-2) = -4.6 for most
    return points, SceneNetOutput(torch.zeros(n, 1), logits, g), is_obj


def test_seed_candidates_follow_the_official_rule():
    points, out, is_obj = _synthetic(graspable=2000)
    g = inference_graspness(out)
    assert torch.all(g[~is_obj] == LOG_FLOOR) and torch.equal(g[is_obj], out.graspness[is_obj])
    cand = candidate_mask(g)
    assert torch.equal(cand, is_obj & (out.graspness > LOG_CANDIDATE))
    edge = torch.zeros(len(g), dtype=torch.bool)
    edge[:200] = True
    assert not candidate_mask(inference_graspness(out, edge))[:200].any()
    # no point above the threshold: the top 0.5 % (rank int(0.005 N) of the descending sort, ties kept)
    _, flat, _ = _synthetic(graspable=0)
    flat.graspness[0::2] = torch.linspace(-6.5, -5.0, 2000)
    cand = candidate_mask(inference_graspness(flat))
    assert int(cand.sum()) == int(0.005 * 4000) + 1 and bool(cand[0::2][-21:].all())


def test_seeds_are_fps_of_candidates_and_deterministic():
    points, out, is_obj = _synthetic(graspable=2000)
    cand = candidate_mask(inference_graspness(out))
    seeds = select_seeds(points, out, n_seeds=256, seed=3)
    assert seeds.shape == (256,) and seeds.dtype == torch.int64
    assert bool(cand[seeds].all()) and len(set(seeds.tolist())) == 256  # FPS: distinct candidates
    assert torch.equal(seeds, select_seeds(points, out, n_seeds=256, seed=3))
    assert not torch.equal(seeds, select_seeds(points, out, n_seeds=256, seed=4))  # another random start
    # the fast FPS is the obvious one, from the same start
    sub = points[cand].numpy()
    assert np.array_equal(farthest_point_indices(sub, 64, 5), _slow_fps(sub, 64, 5))

    # FPS spreads: the seeds cover the candidates better than the first 256 candidates do
    def coverage(idx):
        return float(torch.cdist(points[cand], points[idx]).min(1).values.max())

    assert coverage(seeds) < 0.7 * coverage(cand.nonzero().reshape(-1)[:256])


def test_few_candidates_are_drawn_with_replacement():
    points, out, _ = _synthetic(graspable=200)
    cand = candidate_mask(inference_graspness(out))
    assert 0 < int(cand.sum()) <= 1024
    seeds = select_seeds(points, out, seed=0)
    assert seeds.shape == (1024,) and bool(cand[seeds].all())
    assert len(set(seeds.tolist())) < 1024 and len(set(seeds.tolist())) > 0.8 * int(cand.sum())
    assert torch.equal(seeds, select_seeds(points, out, seed=0))
    with pytest.raises(InputError, match="one view"):
        select_seeds(points, SceneNetOutput(out.features[None], out.objectness_logits[None], out.graspness[None]))


def test_seeds_from_the_network_on_a_view(batch):
    model = SceneNet(TINY).eval()
    with torch.no_grad():
        out = _forward(model, batch)
    seeds = select_seeds(batch["points"][0], out.for_view(0), n_seeds=64, seed=0)
    assert seeds.shape == (64,) and int(seeds.max()) < N


def test_ci_preset_trains_end_to_end_and_loads(root, tmp_path):
    with torch_threads(1):
        summary = train(TASKS["scene"], root, "ci", tmp_path / "run")
    assert summary["steps"] == TASKS["scene"].presets["ci"][2].steps and np.isfinite(summary["final_loss"])
    model = PretrainedModel.from_pretrained(tmp_path / "run")
    assert isinstance(model, SceneNet) and model.config == TASKS["scene"].presets["ci"][0]
    assert (tmp_path / "run" / "metrics.jsonl").is_file() and (tmp_path / "run" / "loss.png").is_file()


def test_scene_task_batches_and_has_graspness(root, tmp_path):
    task = TASKS["scene"]
    assert set(task.presets) >= {"ci", "cpu", "gpu"}
    ds = task.build_dataset(root, ViewCloudConfig(n_points=N), None)
    batch = task.collate([ds.sample(0), ds.sample(1)])
    assert batch["points"].shape == (2, N, 3) and batch["image_hw"].shape == (2, 2)
    assert batch["has_graspness"].tolist() == [1.0, 1.0]
    losses = task.loss(SceneNet(TINY), batch)
    assert losses["loss"].ndim == 0 and float(losses["loss_graspness"]) > 0
    # a scene without a grasp file has all-zero labels: "unknown", so its graspness term is dropped
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(BOX_SCENE, bare / "box_scene.json")
    shutil.copytree(root / "views", bare / "views")
    compute_dataset_graspness(bare)
    b = task.collate([task.build_dataset(bare, ViewCloudConfig(n_points=N), ("box_scene",)).sample(0)])
    assert b["has_graspness"].tolist() == [0.0]
    assert float(task.loss(SceneNet(TINY), b)["loss_graspness"]) == 0.0
    other = dict(ds.sample(0), image_hw=torch.tensor([240, 320]))
    with pytest.raises(InputError, match="several image sizes"):
        task.collate([ds.sample(0), other])


# ---------------------------------------------------------------- the height head (departure, off by default)
HEIGHT = replace(TINY, height_head=True)


def test_dataset_height_is_the_table_frame_z(root, batch):
    ds = ViewCloudDataset(root, ViewCloudConfig(n_points=N))
    a, _ = ds.sample_arrays(0, 0)
    T_table_camera = np.linalg.inv(a["T_camera_table"].astype(np.float64))  # camera' -> table
    z = a["points"].astype(np.float64) @ T_table_camera[2, :3] + T_table_camera[2, 3]
    np.testing.assert_allclose(a["height"], z, atol=1e-5)
    assert batch["height"].shape == batch["objectness"].shape
    # the box stands on the table: its points are above it, the table's are at 0
    obj = a["objectness"].astype(bool)
    assert np.median(a["height"][obj]) > 0.01 and np.abs(a["height"][~obj]).max() < 2e-3


def test_height_head_starts_as_the_loaded_network_and_needs_heights(batch):
    torch.manual_seed(0)
    plain = SceneNet(TINY).eval()
    head = SceneNet(HEIGHT).eval()
    head.load_state_dict(head.adapt_init_state(plain.state_dict()))
    with torch.no_grad():
        a = _forward(plain, batch)
        b = head(batch["points"], batch["pixel_index"], batch["image_hw"], height=batch["height"])
    for k in ("features", "objectness_logits", "graspness"):
        assert torch.equal(getattr(a, k), getattr(b, k)), k  # zero last layer: the identity
    back = SceneNet(TINY)  # and the other way round: a network without the head takes everything else
    back.load_state_dict(back.adapt_init_state(head.state_dict()))
    assert all(torch.equal(v, head.state_dict()[k]) for k, v in back.state_dict().items())
    with pytest.raises(InputError, match="height"):
        _forward(head, batch)
    with pytest.raises(InputError, match=r"height must be \(B, N\)"):
        head(batch["points"], batch["pixel_index"], batch["image_hw"], height=batch["height"][:, :10])
    with pytest.raises(ConfigError, match="freeze_backbone"):
        SceneNetConfig(freeze_backbone=True)
    with pytest.raises(ConfigError, match="height_scales_m"):
        SceneNetConfig(height_head=True, height_scales_m=(0.0,))


@pytest.mark.slow
def test_frozen_backbone_trains_only_the_height_head_and_learns_a_height_rule(batch):
    """Labels that only the height tells apart (above 1 cm: object): the frozen network cannot move its features
    or BatchNorm statistics, and the head learns the rule (objectness accuracy >= 0.99 in 150 steps)."""
    torch.manual_seed(0)
    model = SceneNet(replace(HEIGHT, freeze_backbone=True))
    before = {k: v.clone() for k, v in model.state_dict().items() if not k.startswith("height_mlp.")}
    label = (batch["height"] > 0.01).long()
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    with torch_threads(1):
        model.train()
        for _ in range(150):
            out = model(batch["points"], batch["pixel_index"], batch["image_hw"], False, height=batch["height"])
            losses = model.loss(out, label, batch["graspness"])
            opt.zero_grad()
            losses["loss"].backward()
            opt.step()
    for k, v in model.state_dict().items():
        if k in before:
            assert torch.equal(v, before[k]), k
    assert model.training and not model.backbone.training  # the frozen backbone stays in eval mode
    assert float(losses["acc_objectness"]) >= 0.99

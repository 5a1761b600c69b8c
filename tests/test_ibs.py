import numpy as np
import pytest
import torch

from cadgrasp.errors import FormatError
from cadgrasp.ibs import (
    FCConfig,
    IBSGrid,
    IBSLabelConfig,
    IBSLabeler,
    condition_grid,
    force_closure_score,
    from_network_output,
    ibs_frame,
    ibs_from_point_sets,
    ibs_point_sets,
    load_ibs,
    rank_candidates,
    root_in_ibs,
    save_ibs,
    table_to_ibs,
    to_network_target,
)
from cadgrasp.ibs.distances import PointSet, nearest_bruteforce
from cadgrasp.ibs.ranking import other_clusters, pca_normals
from cadgrasp.kinematics import get_hand
from cadgrasp.structures import SparseIBS

GRID = IBSGrid(40, 0.2)


def _run(S, H, O=None, T=None, cfg=None, z_offset=1.0):
    cfg = cfg or IBSLabelConfig()
    g = cfg.grid
    centres = g.centres(dtype=torch.float64)
    t = lambda a: torch.as_tensor(np.asarray(a, float))  # noqa: E731
    O = S if O is None else O
    T = np.zeros((0, 3)) if T is None else T
    return ibs_from_point_sets(centres, centres[:, 2] + z_offset, t(S), t(O), t(H), t(T), cfg)


def _plane(z, half=0.15, step=0.0025):
    u = np.arange(-half, half + 1e-9, step)
    X, Y = np.meshgrid(u, u, indexing="ij")
    return np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], 1)


def test_grid_uses_voxel_centres():
    c = GRID.centres().numpy()
    assert c.shape == (64000, 3)
    np.testing.assert_allclose(c[0], [-0.0975] * 3, atol=1e-7)
    np.testing.assert_allclose(c[-1], [0.0975] * 3, atol=1e-7)
    ijk, inside = GRID.index_of(c)
    np.testing.assert_array_equal(GRID.flat(ijk), np.arange(64000))
    np.testing.assert_allclose(GRID.centre_of(np.arange(64000)), c, atol=1e-7)
    _, inside = GRID.index_of(np.array([[0.1, 0, 0], [0.0999, 0, 0]]))
    assert inside.tolist() == [False, True]


def test_plane_hand_and_parallel_plane_give_the_mid_plane():
    occ, _, _ = _run(S=_plane(-0.04), H=_plane(0.03))
    z = GRID.centre_of(np.flatnonzero(occ.numpy()))[:, 2]
    assert len(z) > 1000
    assert np.all(np.abs(z - (-0.005)) <= GRID.voxel_m)  # mid-plane z = -0.005 within a voxel


def test_point_hand_and_a_plane_give_the_paraboloid():
    f = 0.05  # hand point at height f above the plane z = 0: bisector z = (x^2 + y^2 + f^2) / (2 f)
    occ, _, _ = _run(S=_plane(0.0, half=0.3, step=0.002), H=np.array([[0.0, 0.0, f]]))
    p = GRID.centre_of(np.flatnonzero(occ.numpy()))
    want = (p[:, 0] ** 2 + p[:, 1] ** 2 + f**2) / (2 * f)
    near = np.hypot(p[:, 0], p[:, 1]) < 0.06
    assert near.sum() > 100
    assert np.all(np.abs(p[near, 2] - want[near]) <= GRID.voxel_m * np.sqrt(3))


def test_without_refinement_the_band_is_thresholded_at_the_centres():
    cfg = IBSLabelConfig(refine=False)
    occ, _, _ = _run(S=_plane(-0.04), H=_plane(0.03), cfg=cfg)
    z = GRID.centre_of(np.flatnonzero(occ.numpy()))[:, 2]
    assert np.all(np.abs(z + 0.005) < GRID.voxel_m)


def test_table_cut():
    occ, _, _ = _run(S=_plane(-0.04), H=_plane(0.03), z_offset=0.0)  # table-frame z = IBS z
    assert not occ.any()  # the mid-plane z = -0.005 is under the table


def test_nearest_neighbour_paths_agree_with_a_slow_loop():
    rng = np.random.default_rng(0)
    P = torch.tensor(rng.uniform(-0.1, 0.1, (300, 3)))
    Q = torch.tensor(rng.uniform(-0.1, 0.1, (500, 3)))
    slow_d = np.array([min(np.linalg.norm(q - p) for p in P.numpy()) for q in Q.numpy()])
    for backend in ("kdtree", "torch"):
        d, i = PointSet(P, backend, chunk=64).query(Q)
        np.testing.assert_allclose(d.numpy(), slow_d, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(Q.numpy() - P.numpy()[i.numpy()], axis=1), slow_d, atol=1e-12)
    d1, _ = nearest_bruteforce(Q.float(), P.float(), chunk=7)
    d2, _ = nearest_bruteforce(Q.float(), P.float(), chunk=10_000)
    torch.testing.assert_close(d1, d2)


@pytest.fixture(scope="module")
def box_ibs(box_scene, box_grasps):
    lab = IBSLabeler(box_scene, "leap")
    return lab, lab.label(box_grasps["leap"])[0]


@pytest.mark.slow
def test_labels_cpu_kdtree_and_chunked_torch_agree(box_scene, box_grasps, box_ibs):
    _, a = box_ibs
    b = IBSLabeler(box_scene, "leap", IBSLabelConfig(nn_backend="torch", chunk=1000)).label(box_grasps["leap"])[0]
    for k in ("occupancy", "other", "thumb"):
        x, y = set(getattr(a, k).tolist()), set(getattr(b, k).tolist())
        assert len(x ^ y) <= max(2, 0.002 * len(x)), k  # float32 ties at voxel borders only


def test_contacts_where_the_hand_touches_the_box_and_nowhere_when_far(box_scene, box_grasps, box_ibs):
    lab, ibs = box_ibs
    assert len(ibs.occupancy) > 500 and len(ibs.other) > 10 and len(ibs.thumb) > 5
    assert set(ibs.other) <= set(ibs.occupancy) and set(ibs.thumb) <= set(ibs.occupancy)
    assert not set(ibs.other) & set(ibs.thumb)
    pts = ibs_point_sets(ibs, frame="table")
    box = box_scene.objects[0]
    for k in ("other", "thumb"):  # contact voxels hug the box surface
        q = np.abs(pts[k] - box.position) - np.asarray(box.asset.size)
        sdf = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
        assert np.all(np.abs(sdf) < 1.5 * GRID.voxel_m + GRID.voxel_m * np.sqrt(3) / 2)
    # the thumb touches the -x face, the fingers the +x face (the bundled grasp)
    assert pts["thumb"][:, 0].mean() < box.position[0] < pts["other"][:, 0].mean()
    g = box_grasps["leap"]
    far = type(g)(g.hand, g.joint_names, g.T_table_wrist.copy(), g.q, None, ["box"], g.point)
    far.T_table_wrist[0, 2, 3] += 0.3
    far.point = ibs_frame(g.T_table_wrist, lab.grasp_points(g)[0], get_hand("leap"))[:, :3, 3]  # keep the frame
    ibs_far = lab.label(far)[0]
    assert len(ibs_far.other) == 0 and len(ibs_far.thumb) == 0


def test_frame_conventions(box_grasps, box_ibs):
    lab, ibs = box_ibs
    g = box_grasps["leap"]
    p = ibs.T_table_ibs[:3, 3]
    R = ibs.T_table_ibs[:3, :3]
    np.testing.assert_allclose(R, g.T_table_wrist[0, :3, :3] @ get_hand("leap").T_root_palm_np[:3, :3])
    T_ibs_root = root_in_ibs(g.T_table_wrist[0], ibs.T_table_ibs)
    np.testing.assert_allclose(T_ibs_root[:3, 3], R.T @ (g.T_table_wrist[0, :3, 3] - p), atol=1e-12)
    np.testing.assert_allclose(table_to_ibs(p[None], ibs.T_table_ibs), [[0, 0, 0]], atol=1e-12)
    # the grasp point lies on the box surface
    from cadgrasp.examples import BOX_SCENE
    from cadgrasp.formats import load_scene

    box = load_scene(BOX_SCENE).objects[0]
    q = np.abs(p - box.position) - np.asarray(box.asset.size)
    assert abs(np.linalg.norm(np.maximum(q, 0)) + min(q.max(), 0)) < 1e-3


def test_encode_decode_roundtrip_and_condition(box_ibs, tmp_path):
    lab, ibs = box_ibs
    x = to_network_target(ibs)
    assert x.shape == (2, 40, 40, 40) and set(np.unique(x[0])) <= {-1, 1} and set(np.unique(x[1])) <= {-1, 1, 2}
    back = from_network_output(x, ibs.T_table_ibs)
    for k in ("occupancy", "other", "thumb"):
        np.testing.assert_array_equal(np.sort(getattr(back, k)), np.sort(getattr(ibs, k)))
    noisy = x + np.random.default_rng(0).normal(0, 0.1, x.shape)  # a network sample near the target
    assert np.array_equal(np.sort(from_network_output(noisy, ibs.T_table_ibs).thumb), np.sort(ibs.thumb))
    cloud = lab.scene_points.scene_set(ibs.T_table_ibs[:2, 3])
    cond = condition_grid(cloud, ibs.T_table_ibs, GRID)
    assert cond.shape == (1, 40, 40, 40) and set(np.unique(cond)) == {0.0, 1.0}
    inside = np.all(np.abs(table_to_ibs(cloud, ibs.T_table_ibs)) < 0.1, axis=1)
    assert 0 < cond.sum() <= inside.sum()
    # storage
    save_ibs(tmp_path / "s.npz", [ibs, back], np.array([[True, False]]), ["view_0000.npz"])
    items, vis, views = load_ibs(tmp_path / "s.npz")
    assert len(items) == 2 and vis.tolist() == [[True, False]] and views == ["view_0000.npz"]
    np.testing.assert_array_equal(items[0].occupancy, ibs.occupancy)
    np.testing.assert_allclose(items[1].T_table_ibs, ibs.T_table_ibs)
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(FormatError, match="corrupt"):
        load_ibs(tmp_path / "bad.npz")
    with pytest.raises(ValueError, match=r"\(2, R, R, R\)"):
        from_network_output(np.zeros((3, 8, 8, 8)), np.eye(4))


def _slab_ibs(thumb_x: float, finger_x: float) -> tuple[SparseIBS, np.ndarray]:
    """A synthetic IBS: two thin walls at x = +-2.5 cm around an object slab, contacts on chosen walls."""
    c = GRID.centres().numpy()

    def wall(x0: float) -> np.ndarray:
        return np.flatnonzero((np.abs(c[:, 0] - x0) < 0.003) & (np.abs(c[:, 1]) < 0.03) & (np.abs(c[:, 2]) < 0.03))

    def near(x0: float, r: float) -> np.ndarray:
        return np.flatnonzero((np.abs(c[:, 0] - x0) < 0.003) & (np.hypot(c[:, 1], c[:, 2]) < r))

    occ = np.union1d(wall(-0.0225), wall(0.0225))
    thumb, other = near(thumb_x, 0.008), near(finger_x, 0.008)
    scene = np.stack(
        np.meshgrid(
            np.linspace(-0.015, 0.015, 7), np.linspace(-0.04, 0.04, 17), np.linspace(-0.04, 0.04, 17), indexing="ij"
        ),
        -1,
    ).reshape(-1, 3)
    return SparseIBS(occ, other, thumb, np.eye(4)), scene


def test_force_closure_high_for_antipodal_low_for_same_side():
    antipodal, scene = _slab_ibs(-0.0225, 0.0225)
    same, _ = _slab_ibs(-0.0225, -0.0225)
    same.other = same.other[GRID.centre_of(same.other)[:, 1] > 0.002]  # fingers beside the thumb, same wall
    same.thumb = same.thumb[GRID.centre_of(same.thumb)[:, 1] < -0.002]
    a = force_closure_score(antipodal, scene)
    b = force_closure_score(same, scene)
    assert a.valid and a.force_closure and a.score > 0.95
    assert not b.valid and not b.force_closure and b.score < 0.2  # no cluster passes: nothing kept
    assert len(a.kept_other) == len(antipodal.other)
    order, scores = rank_candidates([same, antipodal], scene)
    assert order == [1, 0]
    empty = SparseIBS(antipodal.occupancy, np.zeros(0, int), antipodal.thumb, np.eye(4))
    s = force_closure_score(empty, scene)
    assert not s.valid and s.score == -np.inf
    assert rank_candidates([empty, antipodal], scene)[0] == [1, 0]
    assert FCConfig(mu=1.0).cos_cone == pytest.approx(np.sqrt(0.5))


def test_force_closure_score_does_not_depend_on_the_ibs_frame_and_reuses_a_cloud_tree_by_content():
    from cadgrasp.ibs.frame import ibs_to_table
    from cadgrasp.ibs.ranking import scene_tree

    ibs, scene_ibs = _slab_ibs(-0.0225, 0.0225)
    ref = force_closure_score(ibs, scene_ibs)  # T_table_ibs = I: table and IBS frame agree
    rng = np.random.default_rng(3)
    Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Q * np.linalg.det(Q), [0.1, -0.2, 0.3]
    moved = SparseIBS(ibs.occupancy, ibs.other, ibs.thumb, T)
    cloud = ibs_to_table(scene_ibs, T)
    got = force_closure_score(moved, cloud)
    assert got.valid == ref.valid and got.score == pytest.approx(ref.score, abs=1e-9)
    np.testing.assert_array_equal(got.kept_other, ref.kept_other)
    # one tree per cloud content: a copy hits it, a changed cloud (even the same array) builds a new one
    tree = scene_tree(cloud)
    assert scene_tree(cloud.copy()) is tree
    cloud[0] += 1.0
    assert scene_tree(cloud) is not tree


def test_force_closure_score_against_a_slow_per_set_reference():
    """The score computes the normals of the thumb and every cluster in one pass; the reference, one set at a time
    with its own trees and an exhaustive nearest scene point, must give the same score and kept contacts."""
    from cadgrasp.ibs.ranking import other_clusters

    def slow(ibs: SparseIBS, scene: np.ndarray, cfg: FCConfig) -> tuple[float, bool, np.ndarray]:
        surface = GRID.centre_of(ibs.occupancy)
        r = cfg.normal_radius * GRID.voxel_m + 1e-9

        def mean_normal(flat):
            p = GRID.centre_of(flat)
            n = pca_normals(p, surface, r)
            near = scene[np.argmin(np.linalg.norm(p[:, None] - scene[None], axis=-1), axis=1)]
            n = np.where(((n * (p - near)).sum(1) < 0)[:, None], -n, n)
            m = n.mean(0)
            return p.mean(0), m / (np.linalg.norm(m) + 1e-12)

        t, n_t = mean_normal(ibs.thumb)
        best, kept = -np.inf, []
        for c in other_clusters(ibs):
            p_c, n_c = mean_normal(c)
            d = (p_c - t) / (np.linalg.norm(p_c - t) + 1e-12)
            q = min(float(-n_t @ d), float(n_c @ d))
            kept += [c] if q >= cfg.cos_cone else []
            best = max(best, q)
        k = np.concatenate(kept) if kept else np.zeros(0, np.int64)
        return best, len(k) >= cfg.min_kept, k

    ibs, scene = _slab_ibs(-0.0225, 0.0225)
    c = GRID.centre_of(ibs.other)
    # three clusters of other-finger contacts: two on the far wall (apart), one beside the thumb
    far = ibs.other[np.abs(c[:, 1]) < 0.004]
    beside = _slab_ibs(-0.0225, -0.0225)[0].other
    beside = beside[GRID.centre_of(beside)[:, 1] > 0.006]
    far2 = _slab_ibs(-0.0225, 0.0225)[0].occupancy
    cc = GRID.centre_of(far2)
    far2 = far2[(cc[:, 0] > 0) & (np.abs(cc[:, 1] - 0.02) < 0.004) & (np.abs(cc[:, 2]) < 0.006)]
    ibs = SparseIBS(ibs.occupancy, np.union1d(np.union1d(far, beside), far2), ibs.thumb, np.eye(4))
    cfg = FCConfig(min_kept=3)
    got = force_closure_score(ibs, scene, cfg)
    assert got.n_clusters == 3
    ref_score, ref_valid, ref_kept = slow(ibs, scene, cfg)
    assert got.score == pytest.approx(ref_score, abs=1e-12) and got.valid == ref_valid
    np.testing.assert_array_equal(np.sort(got.kept_other), np.sort(ref_kept))
    assert 0 < len(ref_kept) < len(ibs.other)  # some clusters pass, the one beside the thumb does not


def test_pca_normals_and_clusters_against_slow_references():
    wall = GRID.centre_of(np.flatnonzero(np.abs(GRID.centres().numpy()[:, 0] - 0.0125) < 0.003))
    n = pca_normals(wall[:50], wall, 0.0101)
    np.testing.assert_allclose(np.abs(n[:, 0]), 1.0, atol=1e-6)  # a plane x = const has normal +-x
    # clusters vs a breadth-first search over 26-neighbours
    rng = np.random.default_rng(1)
    other = np.unique(rng.choice(64000, 300, replace=False))
    ibs = SparseIBS(other, other, np.zeros(0, int), np.eye(4))
    fast = sorted(sorted(c.tolist()) for c in other_clusters(ibs))
    ijk = {tuple(v): f for v, f in zip(GRID.unflat(other), other)}
    seen, slow = set(), []
    for start in ijk:
        if start in seen:
            continue
        comp, stack = [], [start]
        seen.add(start)
        while stack:
            v = stack.pop()
            comp.append(ijk[v])
            for d in np.ndindex(3, 3, 3):
                w = (v[0] + d[0] - 1, v[1] + d[1] - 1, v[2] + d[2] - 1)
                if w in ijk and w not in seen:
                    seen.add(w)
                    stack.append(w)
        slow.append(sorted(int(x) for x in comp))
    assert fast == sorted(slow)


def test_bad_inputs():
    with pytest.raises(ValueError, match="empty"):
        PointSet(torch.zeros(0, 3))
    with pytest.raises(ValueError):
        IBSGrid(1, 0.2)
    with pytest.raises(ValueError, match="backend"):
        PointSet(torch.zeros(3, 3), backend="faiss")


def test_one_channel_decoding_for_arrays_and_tensors():
    import torch

    from cadgrasp.ibs.encoding import decode_channels

    x = np.zeros((1, 2, 2, 2, 2), np.float32)
    x[0, 0] = [[[1, -1], [1, -1]], [[-1, -1], [-1, -1]]]
    x[0, 1] = [[[1, 2], [-1, 1.4]], [[1.6, -1], [0.4, 1.0]]]
    occ, other, thumb = decode_channels(x)
    assert occ.sum() == 2 and other[0].tolist() == [[[True, False], [False, True]], [[False, False], [False, True]]]
    assert thumb[0].tolist() == [[[False, True], [False, False]], [[True, False], [False, False]]]
    for a, b in zip(decode_channels(torch.from_numpy(x)), (occ, other, thumb)):
        assert np.array_equal(a.numpy(), b)
    for a, b in zip(decode_channels(x[0]), (occ, other, thumb)):  # one grid (2, R, R, R)
        assert np.array_equal(a, b[0])

"""Stage 2's observed-surface term: the energy (values, shell, edges, gradient), its inputs (points near the
IBS, normals towards the camera, frames) and its effect, measured by MuJoCo's exact distances."""

import dataclasses

import numpy as np
import pytest
import torch

from cadgrasp.errors import ConfigError, InputError
from cadgrasp.pipeline import GraspPipeline, PipelineConfig
from cadgrasp.sim_eval import Evaluator
from cadgrasp.stage1 import OracleStage1, OracleViewConfig, oracle_view
from cadgrasp.stage2 import (
    EnergyWeights,
    IBSGraspOptimizer,
    InputConfig,
    OptimizerConfig,
    observed_penetration_energy,
    optimizer_before,
    prepare_inputs,
)
from cadgrasp.structures import SparseIBS

D = torch.float64


def _plane(n: int = 41) -> tuple[torch.Tensor, torch.Tensor]:
    """A 10 cm square of observed points 2.5 mm apart at z = 0, normals +z (the camera above), (1, n*n, 3) each."""
    g = np.linspace(-0.05, 0.05, n)
    pts = torch.tensor([[[x, y, 0.0] for x in g for y in g]], dtype=D)
    nrm = torch.zeros_like(pts)
    nrm[..., 2] = 1.0
    return pts, nrm


def test_energy_counts_depth_behind_the_surface_within_the_shell_only():
    pts, nrm = _plane()
    hand = torch.tensor([[[0.0, 0.0, 0.01], [0.0, 0.0, -0.004], [0.01, 0.0, -0.006], [0.0, 0.0, -0.03]]], dtype=D)
    # in front: 0; behind by 4 and 6 mm: counted; 30 mm behind (the surface's shadow, beyond the 1 cm shell): not
    e = observed_penetration_energy(hand, pts, nrm, shell_m=0.01)
    assert e.item() == pytest.approx(0.004 + 0.006)
    x = hand.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: observed_penetration_energy(p, pts, nrm, 0.01), (x,))


def test_a_point_beside_an_edge_of_the_seen_surface_is_not_inside():
    """A finger beside an unseen side face lies behind the plane of the seen top face, but not under it."""
    pts, nrm = _plane()
    beside = torch.tensor([[[0.065, 0.0, -0.005]]], dtype=D)  # 1.5 cm past the square's edge, 5 mm below it
    under = torch.tensor([[[0.045, 0.0, -0.005]]], dtype=D)
    assert observed_penetration_energy(beside, pts, nrm, 0.01).item() == 0.0
    assert observed_penetration_energy(under, pts, nrm, 0.01).item() == pytest.approx(0.005)


@pytest.fixture(scope="module")
def observed_case(box_scene, box_grasps):
    view = oracle_view(box_scene, ["box"], OracleViewConfig(width=320, height=240))
    cands = OracleStage1(box_scene, box_grasps["leap"], "observed").candidates("observed", view.observation)
    pipe = GraspPipeline("leap", None, PipelineConfig(optimizer=OptimizerConfig(iterations=1)))
    return pipe.rank(cands)[0], view.observation


@pytest.mark.slow
def test_inputs_hold_nearby_observed_points_with_normals_towards_the_camera(observed_case):
    case, obs = observed_case
    np.testing.assert_allclose(case.viewpoint, obs.T_table_camera[:3, 3])
    cfg = InputConfig(seed=0)
    inp = prepare_inputs([case], cfg)
    assert inp.scene is not None and inp.scene.shape == (1, cfg.n_scene, 3) and bool(inp.has_scene[0])
    T = case.ibs.T_table_ibs
    p_table = inp.scene[0].double().numpy() @ T[:3, :3].T + T[:3, 3]
    n_table = inp.scene_normals[0].double().numpy() @ T[:3, :3].T
    assert np.all(np.linalg.norm(p_table - T[:3, 3], axis=1) < cfg.scene_radius_m + 1e-6)
    assert np.all(p_table[:, 2] > cfg.scene_min_height_m - 1e-6)  # the table is the table term's
    # every point is a point of the observed cloud, and its normal faces the camera
    d = np.linalg.norm(case.cloud[None, :, :] - p_table[:200, None, :], axis=-1).min(1)
    assert d.max() < 1e-5
    np.testing.assert_allclose(np.linalg.norm(n_table, axis=1), 1.0, atol=1e-5)
    assert np.all(((case.viewpoint - p_table) * n_table).sum(1) >= 0)
    # the official draws are untouched by the extra points
    plain = prepare_inputs([dataclasses.replace(case, viewpoint=None)], cfg)
    assert plain.scene is None and torch.equal(plain.surface, inp.surface) and torch.equal(plain.other, inp.other)


def test_viewpoint_and_config_are_checked(observed_case):
    case, _ = observed_case
    with pytest.raises(InputError, match="viewpoint"):
        dataclasses.replace(case, viewpoint=np.array([0.0, np.nan, 1.0]))
    with pytest.raises(ConfigError, match="observed_shell_m"):
        OptimizerConfig(observed_shell_m=0.0)
    with pytest.raises(ConfigError, match="scene_radius_m"):
        InputConfig(scene_radius_m=0.0)
    with pytest.raises(ConfigError, match="n_scene"):
        InputConfig(n_scene=0)


@pytest.mark.slow
def test_the_term_keeps_the_hand_out_of_what_the_camera_sees(box_scene, observed_case):
    """A weak IBS (only its contact voxels, as the learned one) lets the official energies push the hand into
    the box; with the term the hand's deepest penetration, by MuJoCo's exact distances, is much smaller."""
    case, _ = observed_case
    ibs = case.ibs
    weak = SparseIBS(np.union1d(ibs.other, ibs.thumb), ibs.other, ibs.thumb, ibs.T_table_ibs)
    inp = prepare_inputs([dataclasses.replace(case, ibs=weak)], InputConfig(seed=0))
    ev = Evaluator(box_scene, "leap")
    depth = {}
    for w in (0.0, 100.0):
        for r in (None, 0.03):
            # the rotation prior off, so that the term is measured against the energies it was measured with
            # and the collision-aware terms off: the official energies with the observed term alone
            cfg = optimizer_before(OptimizerConfig(weights=EnergyWeights(observed=w, rotation=0.0), nearest_radius_m=r))
            res = IBSGraspOptimizer("leap", cfg).optimize(inp)
            assert ("observed" in res.terms) == (w > 0)
            depth[w, r] = -ev.clearance(res.grasps.T_table_wrist[0], res.grasps.q[0], distmax=0.05)
    assert depth[0.0, None] > 0.015  # the official energies (unbounded search): 19 mm measured
    assert depth[100.0, None] < 0.5 * depth[0.0, None]  # 3.0 mm measured
    # the default bounded penetration search (6.1 mm without the term, 4.9 mm with it, measured)
    assert depth[100.0, 0.03] < 0.5 * depth[0.0, None]

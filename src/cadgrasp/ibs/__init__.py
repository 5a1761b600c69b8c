"""Sparse IBS: canonical frame, voxel grid, labels from hand + scene, encodings, storage and force-closure ranking."""

from cadgrasp.formats.ibs import load_ibs, save_ibs
from cadgrasp.ibs.encoding import condition_grid, from_network_output, ibs_point_sets, to_network_target, visible
from cadgrasp.ibs.frame import camera_to_ibs, ibs_frame, ibs_to_table, root_in_ibs, table_to_ibs
from cadgrasp.ibs.grid import IBSGrid
from cadgrasp.ibs.labels import IBSLabelConfig, IBSLabeler, ibs_from_point_sets
from cadgrasp.ibs.ranking import FCConfig, FCScore, force_closure_score, rank_candidates

__all__ = [
    "FCConfig",
    "FCScore",
    "IBSGrid",
    "IBSLabelConfig",
    "IBSLabeler",
    "camera_to_ibs",
    "condition_grid",
    "force_closure_score",
    "from_network_output",
    "ibs_frame",
    "ibs_from_point_sets",
    "ibs_point_sets",
    "ibs_to_table",
    "load_ibs",
    "rank_candidates",
    "root_in_ibs",
    "save_ibs",
    "table_to_ibs",
    "to_network_target",
    "visible",
]

"""PyTorch datasets of what stage 1 trains (see ``docs/datasets.md``).

* :class:`ViewCloudDataset` (a): view cloud -> objectness and log-graspness per point.
* :class:`GraspPoseDataset` (b): (a) plus grasps assigned to seed points: IBS-frame rotation, grasp point,
  wrist pose and joints in the (augmented) camera frame.
* :class:`IBSGridDataset` (c): IBS target grids with the view cloud voxelized in each IBS frame.

All read a dataset folder through :class:`cadgrasp.data.layout.DatasetLayout` and are deterministic in
(seed, index, epoch).
"""

from cadgrasp.data.datasets._common import DatasetError
from cadgrasp.data.datasets.cloud import ViewCloudConfig, ViewCloudDataset
from cadgrasp.data.datasets.grasp_pose import GraspPoseConfig, GraspPoseDataset
from cadgrasp.data.datasets.ibs_grid import IBSGridConfig, IBSGridDataset

__all__ = [
    "DatasetError",
    "GraspPoseConfig",
    "GraspPoseDataset",
    "IBSGridConfig",
    "IBSGridDataset",
    "ViewCloudConfig",
    "ViewCloudDataset",
]

"""How much of the IBS a mean hand already explains: the bisector of the observed cloud and one template hand.

usage: python scripts/template_bisector_iou.py TEST_DATA [--every 10] [--ibs-per-item 4]

For IBS items of TEST_DATA (``IBSGridDataset``, every ``--every``-th view), the IBS labeller's bisector
(``ibs_from_point_sets``, the label rule) between the view's cloud in the item's IBS frame and the template hand of
``cadgrasp.ibs.prior`` (LEAP at the mean joints, root at the median offset of ``data/train``) is compared with the
label: voxel IoU, and other-finger / thumb contact F1 with 1-voxel tolerance, as ``bench models`` scores them
(contacts where the bisector is within the label rule's distances of the template and of the cloud within 6 cm of
the grasp point, a crude stand-in for the unknown target object). The number motivates the IBS model's hand prior
(docs/stage1.md).
"""

import argparse

import numpy as np
import torch

from cadgrasp.bench.model_metrics import contact_f1, voxel_iou
from cadgrasp.data.datasets import IBSGridConfig, IBSGridDataset
from cadgrasp.ibs.frame import table_to_ibs
from cadgrasp.ibs.labels import IBSLabelConfig, ibs_from_point_sets
from cadgrasp.ibs.prior import LEAP_MEAN_Q, LEAP_MEAN_ROOT_IN_IBS_M, template_hand_points
from cadgrasp.kinematics.hand_model import HandModel
from cadgrasp.models.ibs_diffusion import IBSDiffusion


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data")
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--ibs-per-item", type=int, default=4)
    a = ap.parse_args()
    cfg = IBSLabelConfig()
    hand = HandModel("leap", dtype=torch.float32)
    H, thumb = template_hand_points(
        hand, LEAP_MEAN_ROOT_IN_IBS_M, LEAP_MEAN_Q, points_per_link=cfg.hand_points.points_per_link
    )
    centres = cfg.grid.centres("cpu")
    shape = (cfg.grid.resolution,) * 3
    ds = IBSGridDataset(a.data, IBSGridConfig(ibs_per_item=a.ibs_per_item))
    iou, f_other, f_thumb = [], [], []
    for i in range(0, len(ds), a.every):
        s, cloud = ds.sample(i), ds.cloud(i).points_table
        label = IBSDiffusion.decode(s["target"])
        for m in range(s["target"].shape[0]):
            T = s["T_table_ibs"][m].double().numpy()
            S = table_to_ibs(cloud, T)
            S = S[np.abs(S).max(1) < 0.2]
            near = torch.tensor(S[np.linalg.norm(S, axis=1) < 0.06], dtype=torch.float32)
            z = torch.tensor((centres.double().numpy() @ T[:3, :3].T + T[:3, 3])[:, 2])
            S_t = torch.tensor(S, dtype=torch.float32)
            occ, other, th = (
                x.numpy().reshape(shape) for x in ibs_from_point_sets(centres, z, S_t, near, H, H[thumb], cfg)
            )
            iou.append(voxel_iou(occ, label.occupancy[m].numpy()))
            f_other.append(contact_f1(other, label.other[m].numpy()))
            f_thumb.append(contact_f1(th, label.thumb[m].numpy()))
    print(
        f"{len(iou)} IBS of {a.data}: template bisector voxel IoU {np.mean(iou):.3f}, "
        f"other-finger F1 {np.mean(f_other):.3f}, thumb F1 {np.mean(f_thumb):.3f}"
    )


if __name__ == "__main__":
    main()

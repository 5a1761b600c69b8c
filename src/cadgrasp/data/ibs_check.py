"""Synthesis's last filter: a kept grasp's IBS label must pass the force-closure filter.

The paper's pipeline makes no grasp from an IBS that fails the force-closure filter (``cadgrasp.ibs.ranking``:
thumb and an other-finger cluster antipodal within mu = 1): such a candidate is dropped at inference, in the
oracle benchmark and in stage 2's inputs. A held, robust grasp whose own IBS fails it (a wrap or power grasp
whose thumb and finger patches are 45-65 degrees off antipodal; 18-32 % of the kept grasps before this filter)
therefore teaches the IBS model a candidate the pipeline throws away, and is an oracle case that can never be
run. ``IBSCheckConfig.require`` (on by default) drops it: each grasp kept by :func:`cadgrasp.data.synth.
synthesize_scene` is labelled against its complete scene exactly as ``cadgrasp ibs label DIR`` labels it (same
``IBSLabelConfig``) and scored as ``cadgrasp data info`` scores it (same ``FCConfig``); the score is stored as
the ``ibs_fc_score`` column.

It runs on the kept grasps (after the per-object cap), because a label costs ~0.5 s; an object can therefore keep
fewer than ``grasps_per_object``. That order also makes ``cadgrasp data ibs-filter DIR`` (:mod:`cadgrasp.data.
ibs_filter`) exact: applied to a folder synthesized without the filter, it writes the files a run with the filter
would have written (for ``max_rounds = 1``; with more rounds, a run with the filter may go on to another round
where filtered grasps left an object short).
"""

from dataclasses import dataclass, field, replace

import numpy as np

from cadgrasp.ibs.labels import IBSLabelConfig, IBSLabeler
from cadgrasp.ibs.ranking import FCConfig, force_closure_score
from cadgrasp.structures import GraspSet, Scene


@dataclass(frozen=True)
class IBSCheckConfig:
    require: bool = True
    """Drop kept grasps whose complete-scene IBS fails the force-closure filter; False stores every kept grasp."""
    labels: IBSLabelConfig = field(default_factory=IBSLabelConfig)
    """The IBS rule (``cadgrasp ibs label DIR``'s default)."""
    fc: FCConfig = field(default_factory=FCConfig)
    """The force-closure filter (``cadgrasp data info``'s default)."""


class IBSChecker:
    """Scores grasps of one hand in one scene by their complete-scene IBS (scene samples made once, on first use:
    a scene whose candidates all fail validation never pays for them)."""

    def __init__(self, scene: Scene, hand: str, config: IBSCheckConfig | None = None) -> None:
        self.cfg = config or IBSCheckConfig()
        self.scene, self.hand = scene, hand
        self._labeler: IBSLabeler | None = None

    @property
    def labeler(self) -> IBSLabeler:
        if self._labeler is None:
            self._labeler = IBSLabeler(self.scene, self.hand, self.cfg.labels)
        return self._labeler

    def scores(self, grasps: GraspSet) -> tuple[np.ndarray, np.ndarray]:
        """(Q (N,) float, -inf where no contact set is usable; valid (N,) bool). Grasps are labelled one at a
        time, so a grasp's verdict does not depend on the batch it came in."""
        q, ok = np.full(len(grasps), -np.inf), np.zeros(len(grasps), bool)
        for i in range(len(grasps)):
            (ibs,) = self.labeler.label(grasps.subset([i]))
            fc = force_closure_score(ibs, self.labeler.scene_points.scene_set(ibs.T_table_ibs[:2, 3]), self.cfg.fc)
            q[i], ok[i] = fc.score, fc.valid
        return q, ok

    def keep(self, grasps: GraspSet) -> tuple[GraspSet, int]:
        """(the grasps whose IBS passes, with their ``ibs_fc_score`` column; how many were dropped)."""
        q, ok = self.scores(grasps)
        scored = replace(grasps, extras={**(grasps.extras or {}), "ibs_fc_score": q})  # the caller keeps its set
        return scored.subset(np.flatnonzero(ok)), int((~ok).sum())

"""The stage-1 interface: from what a camera sees to IBS candidates for stage 2.

The paper's stage 1 first proposes wrist poses (``WristPoseCandidates``: an IBS frame per candidate) and
then predicts a sparse IBS in each frame; both halves end in ``IBSCandidate`` objects, each carrying the
point cloud it was made from (the observation's, table frame). The IBS ranking (force closure) and stage
2 run on those candidates (``cadgrasp.pipeline``), whichever stage 1 made them: the oracle
(``OracleStage1``, ground truth from simulation) today, the learned model next.
"""

from collections.abc import Callable
from typing import Protocol, runtime_checkable

from cadgrasp.structures import IBSCandidate, Observation


@runtime_checkable
class Stage1(Protocol):
    """Anything that turns an observation into IBS candidates."""

    def propose(self, observation: Observation | None) -> list[IBSCandidate]:
        """IBS candidates (unranked: force-closure fields None) for one single-view observation.

        ``observation`` may be None only for a stage 1 that does not need one (the oracle with the
        complete-scene cloud).
        """
        ...


@runtime_checkable
class RoundedStage1(Stage1, Protocol):
    """A stage 1 with further candidates for the same observation, round by round (the learned stage 1: each
    round the next ``wrist_top_k`` wrist poses); ``propose(o)`` is ``propose_round(o, 0)``."""

    def propose_round(self, observation: Observation | None, round_index: int) -> list[IBSCandidate]:
        """Round ``round_index`` (0, 1, ...) of IBS candidates (unranked) for ``observation``; [] when stage 1 has
        no more. A later round of the observation last proposed reuses what round 0 computed."""
        ...


@runtime_checkable
class ScoringStage1(RoundedStage1, Protocol):
    """A rounded stage 1 that can score its candidates while it makes the others (the learned one on the CPU: its
    last sampling wave leaves a worker idle, which scores the candidates already made)."""

    def propose_round_scored(
        self, observation: Observation | None, round_index: int, score: Callable[[IBSCandidate], IBSCandidate]
    ) -> tuple[list[IBSCandidate], float]:
        """``propose_round``, with ``score`` (candidate -> the candidate with its force-closure fields) applied to
        some or all of the candidates as they are made (the others are returned unranked), and the seconds after
        the last candidate was made that went only to scoring (the IBS ranking's share of the call's time)."""
        ...

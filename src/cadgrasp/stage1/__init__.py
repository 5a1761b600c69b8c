"""Stage 1: observation -> IBS candidates. The interface, the oracle (ground truth) and the learned models."""

from cadgrasp.stage1.base import RoundedStage1, ScoringStage1, Stage1
from cadgrasp.stage1.learned import LearnedStage1, LearnedStage1Config, LearnedWristSamples
from cadgrasp.stage1.oracle import OracleStage1, OracleView, OracleViewConfig, oracle_view

__all__ = [
    "LearnedStage1",
    "LearnedStage1Config",
    "LearnedWristSamples",
    "OracleStage1",
    "OracleView",
    "OracleViewConfig",
    "RoundedStage1",
    "ScoringStage1",
    "Stage1",
    "oracle_view",
]

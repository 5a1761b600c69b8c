"""Stage 1: observation -> IBS candidates. The interface, and the oracle (ground truth) implementation."""

from cadgrasp.stage1.base import Stage1
from cadgrasp.stage1.oracle import OracleStage1, OracleView, OracleViewConfig, oracle_view

__all__ = ["OracleStage1", "OracleView", "OracleViewConfig", "Stage1", "oracle_view"]

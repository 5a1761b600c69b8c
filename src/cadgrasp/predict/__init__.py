"""``CADGrasp``: from one depth image or point cloud to ranked grasps any registered hand can execute.

``CADGrasp.from_pretrained(...)(observation) -> Prediction``; ``save_prediction`` writes its grasps file,
report and pictures. ``cadgrasp predict`` (``cadgrasp.cli.predict``) is the command-line form; see
``docs/predict.md``.
"""

from cadgrasp.predict.config import PredictConfig
from cadgrasp.predict.model import DEFAULT_WEIGHTS_NOTE, WEIGHT_KINDS, CADGrasp, model_info
from cadgrasp.predict.prediction import PAPER_SECONDS_PER_GRASP, STAGES, Prediction, prediction_columns
from cadgrasp.predict.save import save_prediction

__all__ = [
    "CADGrasp",
    "DEFAULT_WEIGHTS_NOTE",
    "PAPER_SECONDS_PER_GRASP",
    "STAGES",
    "WEIGHT_KINDS",
    "PredictConfig",
    "Prediction",
    "model_info",
    "prediction_columns",
    "save_prediction",
]

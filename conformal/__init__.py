"""Conformal uncertainty: trajectory predictors, vectorized DtACI and the shared uncertainty pipeline."""

from .dtaci import DtACI
from .pipeline import DtACIConfig, UncertaintyEstimate, UncertaintyPipeline
from .predictors import ConstantVelocityPredictor, History, Predictor, TruthPredictor

__all__ = [
    "ConstantVelocityPredictor",
    "DtACI",
    "DtACIConfig",
    "History",
    "Predictor",
    "TruthPredictor",
    "UncertaintyEstimate",
    "UncertaintyPipeline",
]

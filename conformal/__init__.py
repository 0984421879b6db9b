"""Conformal uncertainty: trajectory predictors, vectorized DtACI and the shared uncertainty pipeline."""

from .dtaci import DtACI
from .pipeline import DtACIConfig, UncertaintyEstimate, UncertaintyPipeline
from .predictors import ConstantVelocityPredictor, History, Predictor

__all__ = [
    "ConstantVelocityPredictor",
    "DtACI",
    "DtACIConfig",
    "History",
    "Predictor",
    "UncertaintyEstimate",
    "UncertaintyPipeline",
]

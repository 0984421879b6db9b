"""Gumbel Social Transformer trajectory predictor (needs torch: ``pip install -e ".[rl]"``)."""

from .model import GSTConfig, GumbelSocialTransformer, gaussian_nll
from .predictor import DEFAULT_WEIGHTS, GSTPredictor

__all__ = ["DEFAULT_WEIGHTS", "GSTConfig", "GSTPredictor", "GumbelSocialTransformer", "gaussian_nll"]

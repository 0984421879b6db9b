"""Predictors by name, for the CLIs (``--predictor``)."""

from __future__ import annotations

from conformal.predictors import ConstantVelocityPredictor, Predictor

PREDICTORS = ("cv", "gst")


def make_predictor(name: str, dt: float) -> Predictor:
    """``cv``: constant velocity; ``gst``: the Gumbel Social Transformer with the shipped weights."""
    if name == "cv":
        return ConstantVelocityPredictor()
    if name == "gst":
        from conformal.gst import GSTPredictor

        return GSTPredictor.pretrained(dt=dt)
    raise ValueError(f"unknown predictor {name!r}; available: {', '.join(PREDICTORS)}")

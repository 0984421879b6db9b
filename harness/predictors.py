"""Predictors and MPC settings by name, for the CLIs (``--predictor``, ``--mpc-option``)."""

from __future__ import annotations

from functools import cache

from conformal.predictors import ConstantVelocityPredictor, Predictor, TruthPredictor

PREDICTORS = ("cv", "gst")

MPC_PREDICTORS = (*PREDICTORS, "truth")
"""What ``evaluate --predictor`` can give an MPC: also ``truth``, the crowd's true future (privileged: a
diagnostic of what perfect prediction would buy, shown by the harness each step; nothing else can run it)."""


@cache
def _gst():
    from conformal.gst import GSTPredictor

    return GSTPredictor.pretrained()


def make_predictor(name: str, dt: float | None = None) -> Predictor:
    """``cv``: constant velocity; ``gst``: the Gumbel Social Transformer with the shipped weights (loaded
    once per process and shared: the predictor keeps no per-episode state); ``truth`` (an MPC's only, see
    :data:`MPC_PREDICTORS`): a new :class:`~conformal.TruthPredictor`, over the same 5 steps as the others."""
    if name == "cv":
        return ConstantVelocityPredictor()
    if name == "truth":
        return TruthPredictor()
    if name == "gst":
        gst = _gst()
        if dt is not None and abs(dt - gst.dt) > 1e-9:
            raise ValueError(f"the shipped GST weights were trained at dt = {gst.dt} s, not {dt} s")
        return gst
    raise ValueError(f"unknown predictor {name!r}; available: {', '.join(MPC_PREDICTORS)}")


def make_dtaci_config(options: dict):
    """The :class:`~conformal.DtACIConfig` of ``--dtaci-preset`` (``options["dtaci"]``, default "default")."""
    from conformal import DtACIConfig

    return DtACIConfig.preset(options.get("dtaci") or "default")


def make_mpc_config(options: dict):
    """:class:`~planners.mpc.MPCConfig` with ``options["mpc"]`` (a dict of field values) applied.

    Evaluation runs with ``realtime=False`` unless asked otherwise: the numbers must not depend on how
    busy the machine is (late solves are still counted in ``mpc_late_rate``)."""
    from common.config import apply_overrides
    from planners.mpc import MPCConfig

    return apply_overrides(MPCConfig(realtime=False), dict(options.get("mpc") or {}), prefix="mpc.")

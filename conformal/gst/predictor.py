"""GST as a :class:`~conformal.predictors.Predictor`, with the weights that ship in the package."""

from __future__ import annotations

import functools
import warnings
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from common.threads import one_thread_pool

from ..predictors import History
from .model import GSTConfig, GumbelSocialTransformer

WEIGHTS_DIR = Path(__file__).with_name("weights")
DEFAULT_WEIGHTS = WEIGHTS_DIR / "gst_default.pt"
"""Trained on the ``default`` scenario (see ``weights/README.md`` for the command and its log)."""
SIDE_BY_SIDE_THREADS = 2
"""Threads the groups' calls share when they run side by side (the two cores this project is sized for)."""


@dataclass
class GSTPredictor:
    """Predicts with the mean of a trained Gumbel Social Transformer; runs on the CPU, no gradients.

    Every environment is one scene: each tracked human attends to the others tracked in its
    environment. Uses the last ``obs_len`` steps of the history.
    """

    model: GumbelSocialTransformer
    dt: float = 0.25
    """Time step the weights were trained at (s)."""
    name: str = "gst"
    buckets: int = 2
    """Scenes are run in this many groups of similar head counts (fewer padded people per call)."""
    min_bucket: int = 16
    """Fewest scenes per group: a call on a few scenes costs about as much as on many."""
    traced: bool = True
    """Run the model as a TorchScript trace (made on the first call, shared by every predictor of the same
    model): the same kernels on the same inputs, so the same numbers to the bit (tested), with less of
    Python's per-operation cost, which is most of a call's time on one scene (about 1.5x faster there)."""
    side_by_side: bool = True
    """Run the groups' calls at once, one thread each, when torch runs on one thread (as training does; an
    evaluated policy's scene is one group): each call is the same single-threaded work on the same input,
    so the numbers are those of running them one after another (tested), in less time where a core is free
    (about 1.5x on two idle cores). With more torch threads the calls run in turn, on torch's own threads."""
    fixed_shapes: bool = False
    """Run every scene at a shape set by the scene alone instead of grouping by head count: its people
    padded to a multiple of ``people_step`` (unobserved ones fill), in calls of at least ``min_call_scenes``
    scenes (repeats of a scene fill smaller ones). On the CPU a call's kernels depend on its shape, so only
    then are a scene's predictions the same whatever is predicted with it (tested;
    ``benchmarks/bench_batch_invariance.py``): what a batched evaluation needs. Training keeps the grouping,
    which makes fewer calls."""
    people_step: int = 4
    min_call_scenes: int = 16
    """Fewest scenes in a ``fixed_shapes`` call. Where calls stop depending on their size varies with the
    processor (``benchmarks/bench_batch_invariance.py``: from 4 scenes on one machine; on an AVX-512 one, 3
    people from 9 scenes, 8 people from 16)."""
    horizon: int = field(init=False)

    def __post_init__(self) -> None:
        self.model.eval()
        self.horizon = self.model.cfg.pred_len

    def _run(self, pos: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Predicted positions (S, N, K, 2) of the model (its trace unless ``traced`` is off)."""
        if not self.traced:
            return self.model.predict_positions(pos, valid)
        # the plain executor: the optimising one recompiles for every new crowd size (a few ms each)
        with torch.jit.optimized_execution(False):
            return _trace(self.model, pos, valid).predict_positions(pos, valid)

    @classmethod
    def load(cls, path: str | Path, dt: float | None = None) -> GSTPredictor:
        """Weights written by ``gst-train``; ``dt`` (if given) must match the training time step."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"GST weights {str(path)!r} not found")
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
        # building the model draws its initial weights, which the checkpoint's then replace: on a fork of
        # torch's generator, so that loading GST leaves the caller's random numbers (a training run's
        # network initialisation, its action samples) as they were
        with torch.random.fork_rng(devices=[]):
            model = GumbelSocialTransformer(GSTConfig(**checkpoint["config"]))
        model.load_state_dict(checkpoint["state_dict"])
        trained_dt = float(checkpoint["dt"])
        _check_dt(trained_dt, dt)
        return cls(model=model, dt=trained_dt)

    @classmethod
    def pretrained(cls, dt: float | None = None) -> GSTPredictor:
        """The weights shipped with the package (no download). Loaded once per process: every predictor
        made here shares one model (and its trace), read-only; an episode's planner makes one each."""
        model, trained_dt = _shipped_model()
        _check_dt(trained_dt, dt)
        return cls(model=model, dt=trained_dt)

    def predict(self, history: History) -> np.ndarray:
        T = self.model.cfg.obs_len
        pos = history.pos[:, :, -T:]
        valid = history.valid[:, :, -T:]
        if pos.shape[2] < T:  # a shorter window: pad with unobserved steps
            pad = T - pos.shape[2]
            pos = np.concatenate([np.repeat(pos[:, :, :1], pad, axis=2), pos], axis=2)
            valid = np.concatenate([np.zeros(valid.shape[:2] + (pad,), bool), valid], axis=2)
        # Only people seen somewhere in the window can influence anyone (attention is masked to
        # observed pairs), so each scene keeps just those, packed first, and runs in a group of scenes
        # (similar head counts, or one shape): a crowd of 20 of whom a few are in view costs a fraction
        # of the full scene. The others stand still (their rows are unspecified).
        seen = valid.any(axis=2)
        counts = seen.sum(axis=1)
        out = np.repeat(pos[:, :, -1:], self.horizon, axis=2).astype(np.float64)
        groups = self._by_shape(counts) if self.fixed_shapes else self._by_head_count(counts)
        calls = []
        for scenes, people in groups:
            order = np.argsort(~seen[scenes], axis=1, kind="stable")[:, : min(people, pos.shape[1])]
            calls.append((scenes, order, self._packed(pos[scenes], valid[scenes], order, people)))
        if self.side_by_side and len(calls) > 1 and torch.get_num_threads() == 1:
            if self.traced:
                _trace(self.model, *calls[0][2])  # made here, once, not by two threads at the same time
            threads = min(len(calls), SIDE_BY_SIDE_THREADS)
            results = list(one_thread_pool(threads).map(self._call, *zip(*(c[2] for c in calls), strict=True)))
        else:
            results = [self._call(*c[2]) for c in calls]
        for (scenes, order, _), positions in zip(calls, results, strict=True):
            scene, slot = np.nonzero(np.take_along_axis(seen[scenes], order, axis=1))
            out[scenes[scene], order[scene, slot]] = positions[scene, slot]
        return out

    def _packed(
        self, pos: np.ndarray, valid: np.ndarray, order: np.ndarray, people: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The model's inputs for these scenes: the slots ``order`` names, then unobserved people up to
        ``people``; with ``fixed_shapes``, repeats of the scenes up to ``min_call_scenes``."""
        pos = np.take_along_axis(pos, order[:, :, None, None], axis=1)
        valid = np.take_along_axis(valid, order[:, :, None], axis=1)
        if people > order.shape[1]:
            extra = people - order.shape[1]
            pos = np.concatenate([pos, np.zeros((len(pos), extra) + pos.shape[2:])], axis=1)
            valid = np.concatenate([valid, np.zeros((len(valid), extra, valid.shape[2]), bool)], axis=1)
        if self.fixed_shapes and len(pos) < self.min_call_scenes:
            rows = np.resize(np.arange(len(pos)), self.min_call_scenes)
            pos, valid = pos[rows], valid[rows]
        return torch.as_tensor(pos, dtype=torch.float32), torch.as_tensor(valid)

    def _by_head_count(self, counts: np.ndarray) -> list[tuple[np.ndarray, int]]:
        """``buckets`` groups of scenes of similar head counts, each padded to its largest (fewest calls)."""
        by_count = np.argsort(counts, kind="stable")
        groups = max(1, min(self.buckets, len(by_count) // self.min_bucket))
        sized = [(scenes, int(counts[scenes].max(initial=0))) for scenes in np.array_split(by_count, groups)]
        return [(scenes, people) for scenes, people in sized if people > 0]

    def _by_shape(self, counts: np.ndarray) -> list[tuple[np.ndarray, int]]:
        """One group per padded head count (a multiple of ``people_step``), which each scene's own count sets."""
        people = -(-counts // self.people_step) * self.people_step
        return [(np.flatnonzero(people == size), int(size)) for size in np.unique(people[people > 0])]

    def _call(self, pos: torch.Tensor, valid: torch.Tensor) -> np.ndarray:
        with torch.inference_mode():  # thread-local, as is the executor setting _run makes
            return self._run(pos, valid).numpy()


@functools.cache
def _shipped_model() -> tuple[GumbelSocialTransformer, float]:
    predictor = GSTPredictor.load(DEFAULT_WEIGHTS)
    return predictor.model, predictor.dt


_TRACES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""The trace of each model, made once however many predictors run it."""


def _trace(model: GumbelSocialTransformer, pos: torch.Tensor, valid: torch.Tensor):
    """``model`` as a TorchScript trace, recorded on this input the first time. The model has no
    data-dependent branches and the trace keeps its shapes symbolic, so it holds for any number of scenes
    or people. torch.jit is deprecated (still in the pinned torch); where it is gone, the model runs as is."""
    if model not in _TRACES:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            try:
                _TRACES[model] = torch.jit.trace_module(model, {"predict_positions": (pos, valid)}, check_trace=False)
            except (AttributeError, RuntimeError):
                _TRACES[model] = None  # not the model itself: a value holding its key would never be freed
    traced = _TRACES[model]
    return model if traced is None else traced


def _check_dt(trained_dt: float, dt: float | None) -> None:
    if dt is not None and abs(dt - trained_dt) > 1e-9:
        raise ValueError(f"these GST weights were trained at dt = {trained_dt} s; the scenario uses dt = {dt} s")

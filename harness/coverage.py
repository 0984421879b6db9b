"""``coverage-report``: how well DtACI's radii cover the real prediction errors, per horizon.

Runs a scenario with a robot planner, feeds what the robot observes to the uncertainty pipeline, and
reports for every horizon k the share of k-step prediction errors covered by

- DtACI's radius, the discrete random variable over its experts (probability that a radius drawn by
  weight covers the error, before the error was seen): the quantity DtACI's guarantee is about, and
  what the authors' code (which samples an expert each step) realises;
- the summary handed to planners (``--summary``, the weighted mean by default) in force before the
  error was seen;
- the summary that was handed out with the prediction k steps earlier (what a planner's disk covered),

with the mean summary radius and mean error. Writes JSON and plots radius against true error for one
person over time.

    coverage-report --scenario default rushing sf groups --predictor cv --episodes 100 --out runs/coverage
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from common import version
from common.cli import plain
from conformal.pipeline import DtACIConfig, UncertaintyPipeline
from sim.config import ConfigError
from sim.scenario import Scenario, get_scenario

from .methods import UnknownMethodError, check_method
from .predictors import PREDICTORS, make_predictor
from .records import json_safe, write_atomic
from .runner import Job, Outputs, run_job


@dataclass
class CoverageStats:
    """Per-horizon counts for one run."""

    horizon: int
    scores: np.ndarray = None
    covered_before: np.ndarray = None
    covered_at_pred: np.ndarray = None
    covered_dtaci: np.ndarray = None
    radius_sum: np.ndarray = None
    error_sum: np.ndarray = None

    def __post_init__(self):
        K = self.horizon
        self.scores = np.zeros(K, dtype=np.int64)
        self.covered_before = np.zeros(K, dtype=np.int64)
        self.covered_at_pred = np.zeros(K, dtype=np.int64)
        self.covered_dtaci = np.zeros(K)
        self.radius_sum = np.zeros(K)
        self.error_sum = np.zeros(K)

    def add(self, estimate) -> None:
        v = estimate.score_valid
        self.scores += v.sum(axis=(0, 1))
        self.covered_before += (v & (estimate.scores <= estimate.radii_before)).sum(axis=(0, 1))
        self.covered_at_pred += (v & (estimate.scores <= estimate.radii_at_pred)).sum(axis=(0, 1))
        self.covered_dtaci += np.where(v, estimate.covered_prob, 0.0).sum(axis=(0, 1))
        self.radius_sum += np.where(v, estimate.radii_before, 0.0).sum(axis=(0, 1))
        self.error_sum += np.where(v, estimate.scores, 0.0).sum(axis=(0, 1))

    def summary(self) -> dict:
        n = np.maximum(self.scores, 1)
        return {
            "scores": self.scores.tolist(),
            "coverage": (self.covered_dtaci / n).tolist(),
            "coverage_summary": (self.covered_before / n).tolist(),
            "coverage_at_prediction": (self.covered_at_pred / n).tolist(),
            "mean_radius": (self.radius_sum / n).tolist(),
            "mean_error": (self.error_sum / n).tolist(),
        }


class _Coverage:
    """Feeds every live slot's observation to an uncertainty pipeline and counts coverage (a
    :class:`~harness.runner.StepObserver`); keeps the radius/error series of the first episode."""

    def __init__(self, predictor, dtaci: DtACIConfig, seed: int, trace_task: tuple[int, int]):
        self.predictor, self.dtaci, self.seed, self.trace_task = predictor, dtaci, seed, trace_task
        self.stats = CoverageStats(predictor.horizon)
        self.series: list = []  # (slot ids, scores, radii_before, valid) of the traced episode
        self.traced_slot: int | None = None

    def setup(self, world) -> None:
        self.pipeline = UncertaintyPipeline(
            world.num_envs, world.num_humans, self.predictor, world.config.dt, dtaci=self.dtaci, seed=self.seed
        )

    def start(self, envs, tasks) -> None:
        self.pipeline.reset(envs)
        for b, task in zip(envs, tasks):
            if task == self.trace_task:
                self.traced_slot = b

    def step(self, observation, active) -> None:
        estimate = self.pipeline.update(
            observation.human_pos, observation.human_id, observation.human_mask & active[:, None]
        )
        self.stats.add(estimate)
        b = self.traced_slot
        if b is not None:
            self.series.append(
                (
                    observation.human_id[b].copy(),
                    estimate.scores[b].copy(),
                    estimate.radii_before[b].copy(),
                    estimate.score_valid[b].copy(),
                )
            )

    def finish(self, env, task, trajectory) -> None:
        if env == self.traced_slot:
            self.traced_slot = None


def run_coverage(
    scenario: Scenario,
    predictor_name: str,
    episodes: int,
    seed: int = 0,
    method: str = "orca",
    dtaci: DtACIConfig = DtACIConfig(),
    batch_size: int = 32,
    progress=None,
) -> tuple[dict, dict]:
    """Coverage statistics, and the radius/error trace of the longest-tracked person of episode 0."""
    config = scenario.config
    observer = _Coverage(make_predictor(predictor_name, config.dt), dtaci, seed, (seed, 0))
    job = Job(method, scenario, tuple((seed, e) for e in range(episodes)))
    for _ in run_job(job, Outputs(), batch_size, observer=observer):
        if progress is not None:
            progress(1)
    trace = _longest_track(observer.series, config.dt) if observer.series else {}
    return observer.stats.summary(), trace


def _longest_track(series, dt) -> dict:
    """The person with the most scored 1-step errors in the traced episode, as time series."""
    ids = np.array([s[0] for s in series])
    valid = np.array([s[3] for s in series])  # (T, H, K)
    counts = {}
    for t in range(len(series)):
        for h in np.flatnonzero(valid[t, :, 0]):
            counts[(h, ids[t, h])] = counts.get((h, ids[t, h]), 0) + 1
    if not counts:
        return {}
    slot, person = max(counts, key=counts.get)
    rows = [t for t in range(len(series)) if ids[t, slot] == person]
    return {
        "slot": int(slot),
        "person": int(person),
        "time": [t * dt for t in rows],
        "error": [
            [float(series[t][1][slot, k]) if series[t][3][slot, k] else None for k in range(valid.shape[2])]
            for t in rows
        ],
        "radius": [[float(series[t][2][slot, k]) for k in range(valid.shape[2])] for t in rows],
    }


def plot_trace(trace: dict, path: Path, title: str) -> None:
    """Radius vs true error of one person over time, one panel per horizon (the paper's ACI figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    K = len(trace["radius"][0])
    fig, axes = plt.subplots(K, 1, figsize=(7, 1.6 * K + 0.6), sharex=True)
    t = np.array(trace["time"])
    radius = np.array(trace["radius"])
    error = np.array([[np.nan if e is None else e for e in row] for row in trace["error"]])
    for k, ax in enumerate(np.atleast_1d(axes)):
        ax.plot(t, radius[:, k], color="#4a90e2", label="DtACI radius")
        ax.plot(t, error[:, k], color="#d0021b", marker=".", lw=0.8, label="prediction error")
        ax.set_ylabel(f"k={k + 1} (m)")
        if k == 0:
            ax.legend(loc="upper right", fontsize=7)
    np.atleast_1d(axes)[-1].set_xlabel("time (s)")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _table(results: dict, console) -> None:
    from rich.table import Table

    for (scenario, predictor, loss), summary in results.items():
        table = Table(title=f"{scenario} | {predictor} | loss={loss}", title_justify="left")
        table.add_column("horizon k", justify="right")
        for name in (
            "DtACI coverage %",
            "summary coverage %",
            "at prediction %",
            "mean radius m",
            "mean error m",
            "scores",
        ):
            table.add_column(name, justify="right")
        for k in range(len(summary["coverage"])):
            table.add_row(
                str(k + 1),
                f"{100 * summary['coverage'][k]:.2f}",
                f"{100 * summary['coverage_summary'][k]:.2f}",
                f"{100 * summary['coverage_at_prediction'][k]:.2f}",
                f"{summary['mean_radius'][k]:.3f}",
                f"{summary['mean_error'][k]:.3f}",
                str(summary["scores"][k]),
            )
        console.print(table)


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console

    p = argparse.ArgumentParser(
        prog="coverage-report",
        description=plain(__doc__.split("\n\n")[0]),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--version", action="version", version=version())
    p.add_argument("--scenario", nargs="+", default=["default"], help="built-in scenarios or scenario files")
    p.add_argument("--predictor", nargs="+", default=["cv"], help=f"one or more of {', '.join(PREDICTORS)}")
    p.add_argument(
        "--loss",
        nargs="+",
        default=["quantile"],
        choices=["quantile", "paper"],
        help="DtACI expert-weight loss: quantile pinball, or the paper's eq. 4",
    )
    p.add_argument(
        "--summary",
        default="mean",
        choices=["mean", "sample", "max"],
        help="the radius handed to planners: weighted mean, sampled expert, or largest expert",
    )
    p.add_argument("--alpha", type=float, default=0.1, help="target miscoverage (radii aim to cover 1 - alpha)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per scenario")
    p.add_argument("--seed", type=int, default=0, help="base seed")
    p.add_argument("--method", default="orca", help="robot planner driving the episodes")
    p.add_argument("--out", type=Path, default=None, help="directory for coverage.json and the trace plots")
    args = p.parse_args(argv)
    try:
        if args.episodes <= 0:
            raise ValueError(f"--episodes must be positive, got {args.episodes}")
        check_method(args.method)
        for name in args.predictor:
            if name not in PREDICTORS:
                raise ValueError(f"unknown predictor {name!r}; available: {', '.join(PREDICTORS)}")
        scenarios = [get_scenario(s) for s in args.scenario]
        if not 0.0 < args.alpha < 1.0:
            raise ValueError(f"--alpha must lie in (0, 1), got {args.alpha}")
        base = replace(DtACIConfig(), alpha=args.alpha, summary=args.summary)
        if args.out is not None:
            args.out.mkdir(parents=True, exist_ok=True)
    except (ValueError, ConfigError, UnknownMethodError, OSError) as err:
        print(f"coverage-report: error: {err}", file=sys.stderr)
        return 2
    console = Console() if Console().is_terminal else Console(width=150)
    results, traces = {}, {}
    for scenario in scenarios:
        for predictor in args.predictor:
            for loss in args.loss:
                summary, trace = run_coverage(
                    scenario, predictor, args.episodes, args.seed, args.method, replace(base, loss=loss)
                )
                results[(scenario.name, predictor, loss)] = summary
                traces[(scenario.name, predictor, loss)] = trace
                if args.out is not None and trace:
                    plot_trace(
                        trace,
                        args.out / f"trace__{scenario.name}__{predictor}__{loss}.png",
                        f"{scenario.name}, {predictor}, loss={loss}: person {trace['person']}",
                    )
    _table(results, console)
    if args.out is not None:
        payload = {
            "alpha": args.alpha,
            "summary": args.summary,
            "episodes": args.episodes,
            "seed": args.seed,
            "method": args.method,
            "results": [{"scenario": s, "predictor": pr, "loss": lo, **v} for (s, pr, lo), v in results.items()],
            "traces": [{"scenario": s, "predictor": pr, "loss": lo, **v} for (s, pr, lo), v in traces.items()],
        }
        write_atomic(args.out / "coverage.json", json.dumps(json_safe(payload), indent=1) + "\n")
        console.print(f"written: {args.out / 'coverage.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

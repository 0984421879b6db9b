"""Named evaluation suites (``evaluate --suite NAME``) and the measurements the report adds to their episodes.

The ``paper`` suite is the paper's protocol: every method of the toolkit against the four scenarios of its
tables, 5 seeds x 250 episodes each. Learned methods join only when their weights are shipped
(``rl/policies/<method>/policy.pt``); the report lists the ones left out.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from .methods import COST_LIMIT_SWEEP, FALLBACK_SUFFIX
from .records import write_atomic


@dataclass(frozen=True)
class Suite:
    name: str
    methods: tuple[str, ...]
    """Methods that need nothing shipped."""
    learned: tuple[str, ...]
    """Learned methods (and their fallbacks): run when the weights are shipped."""
    scenarios: tuple[str, ...]
    episodes: int
    seeds: tuple[int, ...]
    coverage_episodes: int
    """Episodes per scenario of the DtACI coverage table (capped by ``--episodes``)."""
    cross_methods: tuple[str, ...] = ()
    """Methods also run on each of ``cross_scenarios`` (when shipped): the visible-robot cross-evaluation."""
    cross_scenarios: tuple[str, ...] = ()


SUITES = {
    "paper": Suite(
        name="paper",
        methods=("sf-paper", "orca-paper", "mpc-cost", "orca", "mpc", "orca+fallback"),
        learned=(
            "crowdnavpp",
            "rl-noaci",
            "rl-aci",
            "ours-cv",
            "ours-gst",
            "ours-cv+fallback",
            "ours-gst+fallback",
            *(f"ours-cv-limit{limit}" for limit in COST_LIMIT_SWEEP),
            "ours-cv-visible",
            "ours-cv-20m",
            "ours-cv-stdadv",
            "ours-gst-20m",
            "ours-gst-20m+fallback",
            "ours-gst-20m-anneal",
            "ours-cv-26m-anneal",
            "ours-cv-20m-anneal",
            "ours-gst-26m-anneal",
            "rl-noaci-20m-anneal",
            "rl-aci-20m-anneal",
            "crowdnavpp-20m-anneal",
        ),
        scenarios=("default", "rushing", "sf", "groups"),
        episodes=250,
        seeds=(0, 1, 2, 3, 4),
        coverage_episodes=100,
        cross_methods=("ours-cv", "ours-cv-visible"),
        cross_scenarios=("default+visible",),
    )
}


def shipped(method: str) -> bool:
    """Whether a learned method's weights are in the package."""
    from rl.policy import POLICY_DIR

    return (POLICY_DIR / method.removesuffix(FALLBACK_SUFFIX) / "policy.pt").is_file()


def suite_methods(suite: Suite) -> tuple[list[str], list[str]]:
    """(methods to run, learned methods left out because their weights are not shipped)."""
    try:
        available = [m for m in suite.learned if shipped(m)]
    except ImportError:  # the rl extra (torch) is not installed
        available = []
    return [*suite.methods, *available], [m for m in suite.learned if m not in available]


def cross_cells(suite: Suite, methods: list[str]) -> list[tuple[str, str]]:
    """(method, scenario) pairs run beside the suite's grid: its cross methods that run, on its cross scenarios."""
    return [(m, s) for m in suite.cross_methods if m in methods for s in suite.cross_scenarios]


def coverage_table(scenarios: list, episodes: int, seed: int, out: Path, progress=None) -> dict:
    """DtACI coverage per scenario and predictor (CV; GST when torch is there), cached in ``out``.

    The cache is keyed by what decides the numbers, so a resumed suite does not recompute it.
    """
    from conformal.pipeline import DtACIConfig

    from .coverage import run_coverage

    predictors = ["cv"]
    try:
        import torch  # noqa: F401

        predictors.append("gst")
    except ImportError:
        pass
    key = {"scenarios": [s.name for s in scenarios], "episodes": episodes, "seed": seed, "predictors": predictors}
    cache = out / "coverage.json"
    if cache.is_file():
        cached = json.loads(cache.read_text())
        if cached.get("key") == key:
            return cached
    table = {"key": key, "alpha": DtACIConfig().alpha, "method": "orca", "rows": []}
    for scenario in scenarios:
        for predictor in predictors:
            stats, _ = run_coverage(scenario, predictor, episodes, seed=seed, method="orca", progress=progress)
            table["rows"].append({"scenario": scenario.name, "predictor": predictor, **stats})
    write_atomic(cache, json.dumps(table, indent=2) + "\n")
    return table


def loop_timing(out: Path) -> dict:
    """The real-time loop (`deploy --replay`) on the shipped recording: ms per cycle of each planner."""
    from robot.loop import DeployConfig, GoalConfig
    from robot.recording import SHIPPED_RECORDING, read_recording

    from .deploy import plot_timing, replay, timing_summary

    recording = read_recording(SHIPPED_RECORDING)
    dt = float(recording.header["dt"])
    config = DeployConfig(rate_hz=1.0 / dt, goal=GoalConfig(mode="fixed", goal=tuple(recording.goal)))
    planners = ["mpc", "orca+fallback", *(m for m in ("ours-cv", "ours-gst") if _shipped_quietly(m))]
    per_planner, summary = {}, {}
    for name in planners:
        _, timings, _ = replay(recording, name, config, {"mpc": {"realtime": False}})
        per_planner[name] = timings[1:] or timings  # the first cycle builds the solvers
        summary[name] = timing_summary(per_planner[name], config.rate_hz)
    plot_timing(per_planner, out / "loop_timing.png", config.rate_hz)
    return {"recording": SHIPPED_RECORDING.name, "rate_hz": config.rate_hz, "planners": summary}


def _shipped_quietly(method: str) -> bool:
    try:
        return shipped(method)
    except ImportError:
        return False

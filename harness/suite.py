"""Named evaluation suites (``evaluate --suite NAME``) and the measurements the report adds to their episodes.

The ``paper`` suite is the paper's protocol: every method of the toolkit against the four scenarios of its
tables, 5 seeds x 250 episodes each. Learned methods join only when their weights are shipped
(``rl/policies/<method>/policy.pt``); the report lists the ones left out.
"""

from __future__ import annotations

import json
import lzma
from dataclasses import dataclass
from pathlib import Path

from common import atomic_output

from .methods import COST_LIMIT_SWEEP, FALLBACK_SUFFIX
from .records import EPISODES_FILE, RUN_FILE, episode_key, episode_line, write_atomic

ARCHIVED_EPISODES = "episodes.jsonl.xz"
COVERAGE_FILE = "coverage.json"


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
            "ours-cv-bc",
            "ours-gst-bc",
            "ours-gst-bc+fallback",
            "ours-cv-anneal",
            "ours-gst-bc-20m-anneal",
            "ours-gst-bc-20m-anneal+fallback",
            "ours-gst-bc-26m-anneal",
            "ours-gst-bc-26m-anneal+fallback",
            "ours-gst-bc-28m-anneal",
            "ours-gst-bc-28m-anneal+fallback",
            "ours-gst-bc-30m-anneal",
            "ours-gst-bc-30m-anneal+fallback",
            "ours-gst-bc-30m-swa",
            "ours-gst-bc-30m-swa+fallback",
            "ours-cv-bc-wide",
            "ours-cv-bc-wide+fallback",
            "ours-gst-bc-wide",
            "ours-gst-bc-wide+fallback",
            "ours-cv-bc-wide-fixedstd",
            "ours-cv-bc-wide-fixedstd+fallback",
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


def archive_dir(report: Path, suite: Suite) -> Path:
    """Where a suite's run is kept beside its results page: ``data/suite-NAME`` next to the page."""
    return report.parent / "data" / f"suite-{suite.name}"


def archive_run(out: Path, records: list[dict], archive: Path) -> None:
    """Keep the run beside its page: ``run.json``, the coverage table and every episode record (sorted by
    episode and xz-compressed: the same records give the same file, whatever the worker count), each file
    written atomically. The page's numbers then travel with it: :func:`restore_run` lets a fresh clone
    regenerate or extend it."""
    archive.mkdir(parents=True, exist_ok=True)
    write_atomic(archive / RUN_FILE, (out / RUN_FILE).read_text())
    if (out / COVERAGE_FILE).is_file():
        write_atomic(archive / COVERAGE_FILE, (out / COVERAGE_FILE).read_text())
    with atomic_output(archive / ARCHIVED_EPISODES) as tmp:
        with lzma.open(tmp, "wt", encoding="utf-8") as f:
            for record in sorted(records, key=episode_key):
                f.write(episode_line(record))


def restore_run(archive: Path, out: Path) -> int:
    """Unpack an archived run (:func:`archive_run`) into ``out``, which must hold no run yet; the number of
    episodes restored. ``evaluate --suite NAME --resume`` calls it when ``out`` is empty."""
    if (out / RUN_FILE).exists() or (out / EPISODES_FILE).exists():
        raise FileExistsError(f"{str(out)!r} already holds a run; restore into an empty directory")
    out.mkdir(parents=True, exist_ok=True)
    count = 0
    with atomic_output(out / EPISODES_FILE) as tmp:
        with lzma.open(archive / ARCHIVED_EPISODES, "rt", encoding="utf-8") as src, open(tmp, "w") as dst:
            for line in src:
                dst.write(line)
                count += 1
    if (archive / COVERAGE_FILE).is_file():
        write_atomic(out / COVERAGE_FILE, (archive / COVERAGE_FILE).read_text())
    write_atomic(out / RUN_FILE, (archive / RUN_FILE).read_text())  # last: a run.json means a whole restore
    return count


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
    cache = out / COVERAGE_FILE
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

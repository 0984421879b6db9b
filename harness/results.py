"""From episode records to the paper's tables: per-seed metrics, mean +- std across seeds, files."""

from __future__ import annotations

import csv
import io
import json
import math
from collections import defaultdict

import numpy as np

from sim.metrics import METRIC_KEYS, EpisodeMetrics, aggregate

from .records import episode_key, json_safe

RATE_KEYS = ("sr", "cr", "tr")
WALL_CLOCK_KEYS = ("mpc_mean_solve_ms", "mpc_max_solve_ms", "mpc_late_rate")
"""Diagnostics that depend on the machine's speed and load: kept out of ``summary.json`` (which the seeds
alone decide, byte for byte, whatever ``--workers``) and written to ``timing.json``."""
CSV_UNITS = {"sr": "[0-1]", "cr": "[0-1]", "tr": "[0-1]", "nt": "[s]", "pl": "[m]", "itr": "[0-1]", "sd": "[m]"}
"""Units of summary.csv's columns (rates are fractions there, as in summary.json)."""
HEADERS = {"sr": "SR %", "cr": "CR %", "tr": "TR %", "nt": "NT s", "pl": "PL m", "itr": "ITR %", "sd": "SD m"}


def _metrics(record: dict) -> EpisodeMetrics:
    return EpisodeMetrics(
        outcome=record["outcome"],
        steps=int(record["steps"]),
        time=float(record["time"]),
        path_length=float(record["path_length"]),
        danger_steps=int(record["danger_steps"]),
        danger_distances=tuple(float(d) for d in record["danger_distances"]),
    )


def _mean_std(values: list[float]) -> tuple[float, float]:
    finite = [v for v in values if not math.isnan(v)]
    if not finite:
        return math.nan, math.nan
    return float(np.mean(finite)), float(np.std(finite))


def summarize(records: list[dict]) -> dict:
    """``method -> scenario -> {sr, cr, tr, nt, pl, itr, sd, std, per_seed, episodes, seeds}``.

    Means and (population) standard deviations are across seeds, as the paper reports; metrics that
    are undefined for a seed (NT without successes, SD without danger steps) are left out of its
    mean. Records are sorted first, so the result does not depend on the order episodes finished in.
    """
    groups: dict[tuple[str, str], dict[int, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for record in sorted(records, key=episode_key):
        groups[(record["method"], record["scenario"])][int(record["seed"])].append(record)
    summary: dict = {}
    for (method, scenario), by_seed in groups.items():
        per_seed = {str(seed): aggregate([_metrics(r) for r in recs]) for seed, recs in sorted(by_seed.items())}
        entry: dict = {}
        std: dict = {}
        for key in METRIC_KEYS:
            entry[key], std[key] = _mean_std([m[key] for m in per_seed.values()])
        entry["std"] = std
        entry["per_seed"] = per_seed
        entry["episodes"] = sum(len(r) for r in by_seed.values())
        entry["seeds"] = sorted(by_seed)
        extra = _extra_means(by_seed)
        if extra:
            entry["diagnostics"] = extra
        summary.setdefault(method, {})[scenario] = entry
    return summary


def _extra_means(by_seed: dict[int, list[dict]]) -> dict[str, float]:
    """Means of numeric planner diagnostics carried in the records (e.g. an intervention rate)."""
    known = {
        "method",
        "scenario",
        "seed",
        "episode",
        "outcome",
        "steps",
        "time",
        "path_length",
        "danger_steps",
        "itr",
        "danger_distances",
        *WALL_CLOCK_KEYS,
    }
    values: dict[str, list[float]] = defaultdict(list)
    for recs in by_seed.values():
        for r in recs:
            for k, v in r.items():
                if k not in known and isinstance(v, (int, float)) and not isinstance(v, bool) and v is not None:
                    values[k].append(float(v))
    return {k: float(np.mean(v)) for k, v in sorted(values.items())}


def timing(records: list[dict]) -> dict:
    """``method -> scenario -> {key: mean}`` of the wall-clock diagnostics (:data:`WALL_CLOCK_KEYS`)."""
    values: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for r in records:
        for key in WALL_CLOCK_KEYS:
            if isinstance(r.get(key), (int, float)):
                values[r["method"]][r["scenario"]][key].append(float(r[key]))
    out: dict = {}
    for method, by_scenario in values.items():
        for scenario, by_key in by_scenario.items():
            means = {k: float(np.mean(v)) for k, v in by_key.items()}
            if "mpc_max_solve_ms" in by_key:
                means["mpc_max_solve_ms"] = float(np.max(by_key["mpc_max_solve_ms"]))
            out.setdefault(method, {})[scenario] = means
    return out


def failure_rates(summary: dict) -> dict[tuple[str, str], float]:
    """(method, scenario) -> mean share of steps whose MPC solve failed (methods with an MPC only)."""
    return {
        (m, s): e["diagnostics"]["mpc_failure_rate"]
        for m, by in summary.items()
        for s, e in by.items()
        if "mpc_failure_rate" in e.get("diagnostics", {})
    }


def summary_json(summary: dict) -> str:
    return json.dumps(json_safe(summary), indent=2, sort_keys=True) + "\n"


def summary_csv(summary: dict, scenarios: list[str] | None = None, methods: list[str] | None = None) -> str:
    """One row per (scenario, method), in the order of ``summary.md`` (the run's scenarios, then methods)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    names = [f"{k} {CSV_UNITS[k]}" for k in METRIC_KEYS]
    writer.writerow(["scenario", "method", "episodes", *names, *(f"{k}_std {CSV_UNITS[k]}" for k in METRIC_KEYS)])
    methods = methods or sorted(summary)
    scenarios = scenarios or sorted({s for by in summary.values() for s in by})
    for scenario in scenarios:
        for method in methods:
            e = summary.get(method, {}).get(scenario)
            if e is None:
                continue
            fmt = lambda v: "" if v is None or (isinstance(v, float) and math.isnan(v)) else repr(v)  # noqa: E731
            writer.writerow(
                [
                    scenario,
                    method,
                    e["episodes"],
                    *(fmt(e[k]) for k in METRIC_KEYS),
                    *(fmt(e["std"][k]) for k in METRIC_KEYS),
                ]
            )
    return buf.getvalue()


def format_cell(key: str, mean: float | None, std: float | None, compact: bool = False) -> str:
    """A table cell: ``94.48 ± 1.63``; ``compact`` (narrow terminals) ``94.5±1.6`` (SD keeps 2 decimals)."""
    if mean is None or math.isnan(mean):
        return "-"
    scale = 100.0 if key in RATE_KEYS + ("itr",) else 1.0
    digits = 2 if not compact or key == "sd" else 1
    if std is None or math.isnan(std):
        return f"{mean * scale:.{digits}f}"
    return f"{mean * scale:.{digits}f}{'±' if compact else ' ± '}{std * scale:.{digits}f}"


def summary_markdown(summary: dict, scenarios: list[str], methods: list[str]) -> str:
    """One Markdown table, a row per (scenario, method), for papers and READMEs."""
    head = ["scenario", "method", "episodes", *(HEADERS[k] for k in METRIC_KEYS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * 3 + "---:|" * len(METRIC_KEYS)]
    for scenario in scenarios:
        for method in methods:
            e = summary.get(method, {}).get(scenario)
            if e is None:
                continue
            stds = e["std"] if len(e["seeds"]) > 1 else {}
            cells = [format_cell(k, e[k], stds.get(k)) for k in METRIC_KEYS]
            lines.append("| " + " | ".join([scenario, f"`{method}`", str(e["episodes"]), *cells]) + " |")
    return "\n".join(lines) + "\n"


def _seeds(n: int) -> str:
    return "1 seed" if n == 1 else f"{n} seeds"


def tables(summary: dict, scenarios: list[str], methods: list[str], width: int = 150):
    """One rich Table per scenario: methods as rows, SR CR TR NT PL ITR SD as columns. Below 120 columns
    of terminal the cells are compact (one decimal, no spaces round ±, no box) so a row fits 80 columns."""
    from rich import box
    from rich.table import Table

    compact = width < 120
    out = []
    for scenario in scenarios:
        entries = [(m, summary[m][scenario]) for m in methods if scenario in summary.get(m, {})]
        counts = sorted({f"{e['episodes']} episodes, {_seeds(len(e['seeds']))}" for _, e in entries})
        spread = "; mean ± std across seeds" if any(len(e["seeds"]) > 1 for _, e in entries) else ""
        title = f"scenario: {scenario} ({'; '.join(counts)}{spread})"
        table = (
            Table(
                title=title,
                title_justify="left",
                box=box.SIMPLE_HEAD,
                padding=(0, 0),
                pad_edge=False,
                collapse_padding=True,
            )
            if compact
            else Table(title=title, title_justify="left")
        )
        table.add_column("method", style="bold", no_wrap=not compact)  # a long name wraps, the numbers never
        for key in METRIC_KEYS:
            table.add_column(HEADERS[key], justify="right", no_wrap=True)
        for method, e in entries:
            stds = e["std"] if len(e["seeds"]) > 1 else {}  # one seed has no spread to show
            table.add_row(method, *(format_cell(k, e[k], stds.get(k), compact) for k in METRIC_KEYS))
        out.append(table)
    return out

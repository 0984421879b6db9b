"""The results page of a suite (``docs/results.md``): our numbers beside the paper's, with what differs.

Everything on the page comes from one ``evaluate --suite NAME`` run: the episode records (tables,
bootstrap intervals, bar charts), the coverage and loop-timing measurements the suite adds, the shipped
policies' training logs, and (with ``--backend ray``) the worker-scaling measurement.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from common import atomic_output

from .records import episode_key, write_atomic
from .results import format_cell

PAPER_ROWS = {
    "sf-paper": "SF",
    "orca-paper": "ORCA",
    "mpc-cost": "MPC",
    "crowdnavpp": "CrowdNav++",
    "rl-noaci": "RL w/o ACI",
    "rl-aci": "RL w/ ACI",
    "ours-cv": "Ours w/ CV",
    "ours-gst": "Ours w/ GST",
}
"""Our method standing in for each row of the paper's tables (the same kind of method, not the same code)."""

PAPER = {
    "default": {
        "SF": (15.60, 21.44),
        "ORCA": (67.84, 27.52),
        "MPC": (73.76, 25.52),
        "CrowdNav++": (86.11, 13.81),
        "RL w/o ACI": (92.67, 7.33),
        "RL w/ ACI": (94.08, 5.92),
        "Ours w/ CV": (96.03, 3.73),
        "Ours w/ GST": (96.93, 2.93),
    },
    "rushing": {"MPC": (49.76, 49.84), "Ours w/ GST": (87.17, None)},
    "sf": {"MPC": (89.76, 10.00), "Ours w/ GST": (98.96, None)},
    "groups": {"ORCA": (49.44, 46.72), "SF": (None, 97.4), "MPC": (69.12, 29.76), "Ours w/ GST": (94.13, None)},
}
"""The paper's SR / CR (%) that our notes hold; None where a figure is not in them."""

DIFFERENCES = (
    "**Simulator.** Ours re-implements CrowdNav++'s (RVO2-exact ORCA people, same arena, speeds and time "
    "step); the episodes are different draws ({protocol}; the paper's: 5 seeds x 250).",
    "**Inputs.** `orca-paper` and `sf-paper` get the crowd's true next five positions, like the authors' "
    "baselines; `orca` and `sf` plan on what the robot observes.",
    "**MPC.** The paper's MPC is unreleased: `mpc-cost` is one of its kind (uncertainty only as a cost); "
    "`mpc` is this toolkit's design (disk constraints, personal space, route round standing people, the "
    "evasion check); every `+fallback` method drives with it, under a learned policy along the policy's "
    "action when it takes over (`policy_guide` 1).",
    "**Scenarios.** The authors released no code for rushing, sf or groups; ours are described in the README "
    "and `groups` is calibrated so that `orca-paper` loses what the paper's ORCA loses.",
    "**Learned methods.** Trained here on a 2-core CPU with the CPU network preset (32 wide, 2 heads); 10 M "
    "steps (the paper's: 20 M) unless the name gives the budget (`-20m`, `-26m`, `-28m`, `-30m`); a constant "
    "learning rate unless named `-anneal` or `-bc` (warm-started from the MPC, then annealed); CV predictions unless "
    "named `-gst`; `-swa` is the mean of the weights of the 26 M, 28 M and 30 M policies of one run.",
    "**PL.** The paper's PL adds a jump between episodes to the last step; ours is the path driven.",
    "**Intervals.** ± is the standard deviation across seeds (the paper's convention); [lo, hi] is a "
    "bootstrap 95 % interval over the pooled episodes.",
)


def _rerun_what(methods: list[str], scenarios: list[str]) -> str:
    """What one ``--rerun`` / ``--rerun-scenario`` of the run dropped and ran again, in words."""
    parts = []
    if methods:
        parts.append(f"{', '.join(f'`{m}`' for m in methods)} rerun (`--rerun`)")
    if scenarios:
        parts.append(f"every method on {', '.join(f'`{s}`' for s in scenarios)} rerun (`--rerun-scenario`)")
    return " and ".join(parts)


def bootstrap_interval(values: np.ndarray, resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap 95 % interval of the mean (fixed seed: the page is reproducible)."""
    from scipy.stats import bootstrap

    values = np.asarray(values, dtype=float)
    if len(values) < 2 or np.all(values == values[0]):
        return float(values.mean()), float(values.mean())
    result = bootstrap(
        (values,), np.mean, n_resamples=resamples, method="percentile", rng=np.random.default_rng(seed), vectorized=True
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def outcome_intervals(records: list[dict]) -> dict[tuple[str, str], dict[str, tuple[float, float]]]:
    """``(method, scenario) -> {"sr": (lo, hi), "cr": (lo, hi)}`` from the pooled episodes."""
    outcomes: dict[tuple[str, str], list[str]] = defaultdict(list)
    for record in sorted(records, key=episode_key):
        outcomes[(record["method"], record["scenario"])].append(record["outcome"])
    return {
        key: {
            "sr": bootstrap_interval(np.array([o == "success" for o in values])),
            "cr": bootstrap_interval(np.array([o == "collision" for o in values])),
        }
        for key, values in outcomes.items()
    }


def plot_rates(summary: dict, intervals: dict, scenarios: list[str], methods: list[str], path: Path) -> None:
    """Grouped bars of SR and CR per scenario, with the bootstrap intervals as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(max(7, 1.6 * len(scenarios) + 0.25 * len(methods)), 6), sharex=True)
    width = 0.8 / max(len(methods), 1)
    x = np.arange(len(scenarios))
    colours = plt.get_cmap("tab20")(np.linspace(0, 1, max(len(methods), 2)))
    for ax, key, label in zip(axes, ("sr", "cr"), ("SR %", "CR %"), strict=True):
        for i, method in enumerate(methods):
            means = np.array([100 * summary.get(method, {}).get(s, {}).get(key, np.nan) for s in scenarios])
            lo_hi = np.array([intervals.get((method, s), {}).get(key, (np.nan, np.nan)) for s in scenarios]) * 100
            errors = np.abs(np.stack([means - lo_hi[:, 0], lo_hi[:, 1] - means]))
            offset = x + (i - (len(methods) - 1) / 2) * width
            ax.bar(offset, means, width, yerr=errors, capsize=2, color=colours[i], label=method)
            paper = [_paper_figure(s, method, key) for s in scenarios]
            ax.plot(offset, paper, "kD", ms=4, label="paper" if i == 0 else None)
        ax.set_ylabel(label)
        ax.set_ylim(0, 100)
        ax.grid(axis="y", alpha=0.3)
    axes[-1].set_xticks(x, scenarios)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=min(len(labels), 4), fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def _paper_figure(scenario: str, method: str, key: str) -> float:
    """The paper's SR or CR (%) for the row ``method`` stands in for; NaN when there is none."""
    figures = PAPER.get(scenario, {}).get(PAPER_ROWS.get(method, ""))
    value = None if figures is None else figures[0 if key == "sr" else 1]
    return np.nan if value is None else value


def _paper_cell(scenario: str, method: str) -> tuple[str, str]:
    row = PAPER_ROWS.get(method)
    if row is None:
        return "—", "—"
    figures = PAPER.get(scenario, {}).get(row)
    if figures is None:
        return row, "not in our notes"
    return row, " / ".join("—" if v is None else f"{v:.2f}" for v in figures)


def _interval(lo_hi: tuple[float, float]) -> str:
    return f"[{100 * lo_hi[0]:.1f}, {100 * lo_hi[1]:.1f}]"


def results_tables(summary: dict, intervals: dict, scenarios: list[str], methods: list[str]) -> str:
    lines = []
    for scenario in scenarios:
        lines += [
            f"### {scenario}",
            "",
            "| method | paper row | paper SR / CR | SR % | SR 95 % | CR % | CR 95 % "
            "| TR % | NT s | PL m | ITR % | SD m |",
            "|---|---|---|---:|---|---:|---|---:|---:|---:|---:|---:|",
        ]
        for method in methods:
            entry = summary.get(method, {}).get(scenario)
            if entry is None:
                continue
            std = entry.get("std", {})
            row, paper = _paper_cell(scenario, method)
            ci = intervals[(method, scenario)]
            cells = [format_cell(k, entry[k], std.get(k)) for k in ("sr", "cr", "tr", "nt", "pl", "itr", "sd")]
            lines.append(
                f"| `{method}` | {row} | {paper} | {cells[0]} | {_interval(ci['sr'])} | {cells[1]} | "
                f"{_interval(ci['cr'])} | {' | '.join(cells[2:])} |"
            )
        lines.append("")
    return "\n".join(lines)


def coverage_section(coverage: dict) -> str:
    rows = coverage["rows"]
    horizons = len(rows[0]["coverage"]) if rows else 0
    head = " | ".join(f"k={k + 1}" for k in range(horizons))
    lines = [
        f"DtACI coverage (%) of the k-step prediction errors at alpha = {coverage['alpha']} (target "
        f"{100 * (1 - coverage['alpha']):.0f} %; the paper reports 90.2 to 92.3 %), robot driven by "
        f"`{coverage['method']}`, {coverage['key']['episodes']} episodes per scenario, seed {coverage['key']['seed']}:",
        "",
        f"| scenario | predictor | {head} | mean radius m (k=1 / k={horizons}) |",
        "|---|---|" + "---:|" * horizons + "---:|",
    ]
    for row in rows:
        cells = " | ".join(f"{100 * c:.1f}" for c in row["coverage"])
        radius = row["mean_radius"]
        lines.append(f"| {row['scenario']} | {row['predictor']} | {cells} | {radius[0]:.3f} / {radius[-1]:.3f} |")
    return "\n".join(lines)


def timing_section(timing: dict) -> str:
    lines = [
        f"`deploy --replay` on the shipped recording `{timing['recording']}` ({timing['rate_hz']:g} Hz): "
        "detections to wheel command, per cycle.",
        "",
        "| planner | median ms | p95 ms | headroom at p95 |",
        "|---|---:|---:|---:|",
    ]
    for name, summary in timing["planners"].items():
        cycle = summary["cycle"]
        headroom = summary["headroom_p95"]
        lines.append(f"| `{name}` | {cycle['median_ms']:.2f} | {cycle['p95_ms']:.2f} | {headroom:.0f}x |")
    return "\n".join(lines + ["", "![loop timing](img/loop_timing.png)"])


def scaling_section(scaling: dict | None, episodes_total: int) -> str:
    if scaling is None:
        return (
            "Not measured in this run: the suite measures it when run with `--backend ray` "
            "(`benchmarks/bench_ray_scaling.py` alone does the same)."
        )
    rate = {int(w): r for w, r in scaling["episodes_per_s"].items()}
    one = rate[min(rate)]
    rounds = {int(w): r for w, r in scaling.get("episodes_per_s_rounds", {}).items()}
    timed = (
        f"the median of {len(rounds[min(rate)])} timings of {scaling['episodes']} episodes per point, the worker "
        "counts taken in turn"
        if rounds
        else f"{scaling['episodes']} episodes per point"
    )
    columns = ["workers", "episodes/s", *(["each timing"] if rounds else []), "ideal", "efficiency"]
    lines = [
        f"Episodes per second against Ray workers (`{scaling['method']}` on `{scaling['scenario']}`, {timed}, "
        f"local processes standing in for machines on a {scaling['cpus']}-CPU machine):",
        "",
        "| " + " | ".join(columns) + " |",
        "|" + "---:|" * len(columns),
    ]
    for w in sorted(rate):
        ideal = one * w / min(rate)
        each = [", ".join(f"{r:.2f}" for r in rounds[w])] if rounds else []
        cells = [str(w), f"{rate[w]:.2f}", *each, f"{ideal:.2f}", f"{100 * rate[w] / ideal:.0f} %"]
        lines.append("| " + " | ".join(cells) + " |")
    per_worker = one / min(rate)
    lines += [
        "",
        f"At {per_worker:.2f} episodes/s per worker (this method; the suite's mix differs), the suite's "
        f"{episodes_total:,} episodes would take: "
        + ", ".join(
            f"{n} machine{'s' if n > 1 else ''} x {scaling['cpus']} CPUs "
            f"{episodes_total / (per_worker * n * scaling['cpus']) / 60:.1f} min"
            for n in (1, 4, 16)
        )
        + " (ideal scaling).",
        "",
        "![Ray scaling](img/ray_scaling.png)",
    ]
    return "\n".join(lines)


def learned_section(
    policies: dict, missing: list[str], summary: dict, scenarios: list[str], cross: tuple | None = None
) -> str:
    lines = []
    if policies:
        lines += ["| policy | env steps | wall time h | cost limit | command |", "|---|---:|---:|---:|---|"]
        for name, meta in policies.items():
            lines.append(
                f"| `{name}` | {meta['steps']:,} | {meta['seconds'] / 3600:.1f} | "
                f"{'— (no Lagrangian)' if meta['cost_limit'] is None else meta['cost_limit']} | "
                f"`{meta['command']}` |"
            )
        lines += ["", "![learning curves](img/learning_curves.png)", ""]
        lines.append(sweep_section(policies, summary, scenarios))
        if cross:
            lines.append(cross_section(summary, *cross))
    if missing:
        lines.append(
            "Not in this run (no shipped weights): " + ", ".join(f"`{m}`" for m in missing) + "; the paper rows "
            "they stand for stay without a counterpart."
        )
    return "\n".join(lines)


def sweep_section(policies: dict, summary: dict, scenarios: list[str]) -> str:
    """``ours-cv`` at each shipped cost limit: the training's last cost and λ, and SR / CR per scenario."""
    sweep = sorted(
        (
            (meta["cost_limit"], name)
            for name, meta in policies.items()
            if (name == "ours-cv" or name.startswith("ours-cv-limit")) and meta["cost_limit"] is not None
        ),
        key=lambda limit_name: limit_name[0],
    )
    if len(sweep) < 2:
        return "Cost-limit sweep: not shipped yet (one `ours-cv` cost limit), `ours-cv-limit*` run once it is.\n"
    lines = [
        "### Cost-limit sweep",
        "",
        "`ours-cv` trained at each cost limit, everything else equal (seed, budget, network). Training cost and "
        f"λ: mean over the last 20 training iterations. NT (navigation time of successes) and ITR (share of steps "
        f"intruding on someone's space) on `{scenarios[0]}`: the efficiency and the intrusion a higher limit "
        "trades. Then SR / CR % per scenario.",
        "",
        "| cost limit | policy | training cost | λ | NT s | ITR % | " + " | ".join(scenarios) + " |",
        "|---:|---|---:|---:|---:|---:|" + "---|" * len(scenarios),
    ]
    for limit, name in sweep:
        meta = policies[name]
        rates = []
        for scenario in scenarios:
            entry = summary.get(name, {}).get(scenario)
            rates.append("—" if entry is None else f"{100 * entry['sr']:.2f} / {100 * entry['cr']:.2f}")
        first = summary.get(name, {}).get(scenarios[0], {})
        nt, itr = first.get("nt"), first.get("itr")
        lines.append(
            f"| {limit} | `{name}` | {_maybe(meta.get('final_cost'))} | {_maybe(meta.get('final_lambda'))} | "
            f"{_maybe(nt)} | {_maybe(None if itr is None else 100 * itr)} | " + " | ".join(rates) + " |"
        )
    return "\n".join(lines) + "\n"


def cross_section(summary: dict, methods: tuple[str, ...], scenarios: tuple[str, ...]) -> str:
    """Each policy of ``methods`` (the one trained with the robot invisible, then the one trained visible, on
    the last of ``scenarios``) on each of ``scenarios`` (evaluated each way)."""
    ran = [m for m in methods if all(s in summary.get(m, {}) for s in scenarios)]
    if len(ran) < len(methods):
        absent = ", ".join(f"`{m}`" for m in methods if m not in ran)
        lead = f"Visible-robot cross-evaluation: {absent} not shipped yet"
        if not ran:
            return lead + ".\n"
        lead += "; the half that is:"
    else:
        invisible, visible = methods
        lead = (
            f"### Visible-robot cross-evaluation\n\nTrained with the robot invisible to humans (`{invisible}`) or "
            f"visible (`{visible}`, trained on `{scenarios[-1]}`), each evaluated both ways. SR / CR %, "
            "mean ± std across seeds:"
        )
    lines = [
        lead,
        "",
        "| policy | " + " | ".join(f"on `{s}`" for s in scenarios) + " |",
        "|---|" + "---|" * len(scenarios),
    ]
    for method in ran:
        cells = []
        for scenario in scenarios:
            e = summary[method][scenario]
            cells.append(
                f"{100 * e['sr']:.2f} ± {100 * e['std']['sr']:.2f} / {100 * e['cr']:.2f} ± {100 * e['std']['cr']:.2f}"
            )
        lines.append(f"| `{method}` | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _maybe(value: float | None) -> str:
    return "—" if value is None else f"{value:.2f}"


def write_report(
    path: Path,
    *,
    summary: dict,
    records: list[dict],
    scenarios: list[str],
    methods: list[str],
    missing: list[str],
    coverage: dict,
    timing: dict,
    scaling: dict | None,
    policies: dict,
    run: dict,
    cross: tuple | None = None,
) -> None:
    """Write the page and its figures (``img/`` beside it), each file atomically."""
    img = path.parent / "img"
    img.mkdir(parents=True, exist_ok=True)
    intervals = outcome_intervals(records)
    plot_rates(summary, intervals, scenarios, methods, img / "results_sr_cr.png")
    resumed = run.get("invocations", 1) > 1
    provenance = (
        f"{'Started' if resumed else 'Generated'} by `{run['command']}`; its episodes ran"
        f" in {run['wall_s'] / 60:.1f} min{_invocations(run)} on the {run['backend']} back end "
        f"({run['workers']} worker{'s' if run['workers'] > 1 else ''}"
        f"{' in the last invocation' if resumed else ''}) on {run['machine']}, "
        f"commit `{run['git_commit']}`"
        f"{' (uncommitted changes)' if run['git_dirty'] else ''}, {run['created']}"
        + "".join(
            f"; {', '.join(f'`{m}`' for m in added)} added on resume at commit `{commit}`"
            f"{' (uncommitted changes)' if dirty else ''}"
            for added, commit, dirty in run.get("methods_added", [])
        )
        + "".join(
            f"; {_rerun_what(methods, scenarios)} at commit `{commit}`{' (uncommitted changes)' if dirty else ''}"
            for methods, scenarios, commit, dirty in run.get("reruns", [])
        )
        + f". {len(records):,} episodes."
        + (
            f" The run's description and every episode record are in `{run['archive']}/` beside this page: on a"
            " fresh clone the same command with `--resume` restores them and runs only what is missing."
            if run.get("archive")
            else ""
        )
    )
    sections = [
        "# Results: the paper's protocol on this toolkit",
        "",
        provenance,
        "",
        "What differs from the paper, beside every number below:",
        "",
        *(f"- {d}".replace("{protocol}", run["protocol"]) for d in DIFFERENCES),
        "",
        "## Success and collision rates",
        "",
        "![SR and CR per scenario](img/results_sr_cr.png)",
        "",
        results_tables(summary, intervals, scenarios, methods),
        "## Learned policies",
        "",
        learned_section(policies, missing, summary, scenarios, cross),
        "",
        "## Conformal coverage",
        "",
        coverage_section(coverage),
        "",
        "## Real-time loop",
        "",
        timing_section(timing),
        "",
        "## Scaling on Ray",
        "",
        scaling_section(scaling, run["episodes_total"]),
        "",
    ]
    write_atomic(path, "\n".join(sections))


def _invocations(run: dict) -> str:
    count, estimated = run.get("invocations", 1), run.get("estimated_invocations", 0)
    if count < 2:
        return ""
    return f" (over {count} invocations: the run was resumed{f'; {estimated} of them estimated' if estimated else ''})"


def shipped_policies(methods: list[str], img: Path) -> dict:
    """Budget, wall time, cost limit and command of each shipped learned policy run; their curves as PNG."""
    import torch

    from rl.curves import plot_curves, read_history
    from rl.policy import POLICY_DIR

    policies, histories = {}, {}
    for method in dict.fromkeys(m.removesuffix("+fallback") for m in methods):
        folder = POLICY_DIR / method
        if not (folder / "policy.pt").is_file():
            continue
        payload = torch.load(folder / "policy.pt", map_location="cpu", weights_only=False)
        command = (folder / "COMMAND.md").read_text().strip().splitlines() if (folder / "COMMAND.md").is_file() else []
        policies[method] = {
            "steps": int(payload["steps"]),
            "seconds": float(payload["seconds"]),
            # a plain-PPO run logs the default limit but never uses it
            "cost_limit": payload["config"].get("cost_limit") if payload["config"].get("lagrangian", True) else None,
            "command": next((line.strip("` ") for line in command if line.strip().startswith("`train")), "—"),
        }
        if (folder / "history.jsonl").is_file():
            history = read_history(folder)
            histories[method] = history
            last = history[-20:]
            costs = [h["episode_cost"] for h in last if h.get("episode_cost") is not None]
            policies[method]["final_cost"] = float(np.mean(costs)) if costs else None
            policies[method]["final_lambda"] = float(np.mean([h["lambda"] for h in last])) if last else None
    if histories:
        img.mkdir(parents=True, exist_ok=True)
        limits = {method: policies[method]["cost_limit"] for method in histories}  # None: no Lagrangian
        plot_curves(histories, img / "learning_curves.png", limits=limits)
    return policies


def plot_scaling(scaling: dict, path: Path) -> None:
    """Episodes per second against workers, beside the ideal line through one worker."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    workers = np.array(sorted(int(w) for w in scaling["episodes_per_s"]))
    rates = np.array([scaling["episodes_per_s"][str(w)] for w in workers])
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(workers, rates[0] * workers / workers[0], "--", color="#7b7b7b", label="ideal")
    ax.plot(workers, rates, "o-", color="#4a90e2", label=f"{scaling['method']} on {scaling['scenario']}")
    ax.set_xlabel("Ray workers")
    ax.set_ylabel("episodes / s")
    ax.set_xticks(workers)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)

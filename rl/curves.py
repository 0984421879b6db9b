"""Learning curves of training runs: episode reward, episode cost against its limit, lambda, and the
success rate, per million environment steps, from each run's ``history.jsonl`` (or its ``train.log``).

    python -m rl.curves runs/train/ours-cv runs/train/rl-aci --out docs/learning_curves.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from common import atomic_output

PANELS = (
    ("episode_return", "episode reward"),
    ("episode_cost", "episode cost"),
    ("lambda", "lambda"),
    ("success_rate", "success rate (training episodes)"),
)


def read_history(run: Path) -> list[dict]:
    """A run's per-iteration rows: its ``history.jsonl``, or, where a folder keeps only the text log (a probe
    committed without it), the iteration lines of its ``train.log``."""
    path = Path(run) / "history.jsonl"
    if path.is_file():
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    log = Path(run) / "train.log"
    if log.is_file():
        return history_from_log(log)
    raise FileNotFoundError(f"neither {str(path)!r} nor {str(log)!r} found (a run directory written by train)")


def history_from_log(log: Path) -> list[dict]:
    """The iteration rows of a ``train.log``, one per iteration in order. A resume goes back to the last
    checkpoint and logs the iterations after it again; the later line is the one the run continued from. A line
    cut short by a kill is skipped (the resume logs that iteration again)."""
    rows: dict[int, dict] = {}
    for line in Path(log).read_text().splitlines():
        if line.startswith("{"):
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if "iteration" in row:
                rows[row["iteration"]] = row
    if not rows:
        raise ValueError(f"{str(log)!r} holds no iteration lines (a log written by train)")
    return [rows[i] for i in sorted(rows)]


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Moving average over ``window`` iterations (NaN-aware), same length."""
    finite = np.isfinite(values)
    kernel = np.ones(window)
    total = np.convolve(np.where(finite, values, 0.0), kernel, mode="same")
    count = np.convolve(finite.astype(float), kernel, mode="same")
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def plot_curves(
    runs: dict[str, list[dict]], path: Path, window: int = 20, limits: dict[str, float | None] | None = None
) -> None:
    """One panel per entry of ``PANELS``, a line per run; the cost panel marks each run's cost limit
    (``limits[label]``, None for a run without the Lagrangian; by default the limit its history logs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 3.4))
    for label, rows in runs.items():
        steps = np.array([r["step"] for r in rows]) / 1e6
        for ax, (key, _) in zip(axes, PANELS):
            values = np.array([np.nan if r.get(key) is None else r.get(key, np.nan) for r in rows], dtype=float)
            (line,) = ax.plot(steps, smooth(values, window), label=label, lw=1.2)
            if key == "episode_cost" and rows and rows[0].get("lambda") is not None:
                limit = rows[-1].get("cost_limit") if limits is None else limits.get(label)
                if limit is not None:
                    ax.axhline(limit, color=line.get_color(), ls=":", lw=1)
    for ax, (_, title) in zip(axes, PANELS):
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("environment steps (millions)")
        ax.grid(alpha=0.3)
    axes[1].text(0.98, 0.95, "dotted: cost limit", transform=axes[1].transAxes, ha="right", va="top", fontsize=7)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rl.curves", description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (written by train)")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    parser.add_argument("--window", type=int, default=20, help="iterations of the moving average (default 20)")
    args = parser.parse_args(argv)
    try:
        runs = {run.name: read_history(run) for run in args.runs}
    except (FileNotFoundError, ValueError) as err:
        print(f"curves: error: {err}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    plot_curves(runs, args.out, args.window)
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

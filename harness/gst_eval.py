"""``gst-eval``: ADE and FDE of GST and constant velocity on held-out simulated data, per scenario.

Fresh episodes (seeds apart from training) are run for each scenario; every track observed for at least
two steps with a full five-step future is predicted by both models through the same Predictor interface
the pipeline uses. ADE is the mean error over the five steps, FDE the error at the fifth (m).

    gst-eval --scenario default rushing sf groups --episodes 100 --seed 5000 --out runs/gst-eval.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from common import version
from common.cli import plain
from conformal.predictors import ConstantVelocityPredictor, History, Predictor
from sim.config import ConfigError
from sim.scenario import get_scenario

from .gst_data import collect
from .records import write_atomic


def displacement_errors(
    predictor: Predictor, data: dict[str, np.ndarray], dt: float, batch: int = 512
) -> tuple[np.ndarray, np.ndarray]:
    """Per-track ADE and FDE of ``predictor`` on eligible tracks of ``data`` (gst-data windows)."""
    eligible = data["obs_valid"][..., -2:].all(-1) & data["fut_valid"].all(-1)
    ade, fde = [], []
    for start in range(0, len(data["obs_pos"]), batch):
        sl = slice(start, start + batch)
        pred = predictor.predict(History(data["obs_pos"][sl].astype(np.float64), data["obs_valid"][sl], dt))
        err = np.linalg.norm(pred - data["fut_pos"][sl], axis=-1)
        ade.append(err.mean(-1)[eligible[sl]])
        fde.append(err[..., -1][eligible[sl]])
    return np.concatenate(ade), np.concatenate(fde)


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console
    from rich.table import Table

    p = argparse.ArgumentParser(
        prog="gst-eval",
        description=plain(__doc__.split("\n\n")[0]),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--version", action="version", version=version())
    p.add_argument(
        "--scenario", nargs="+", default=["default", "rushing", "sf", "groups"], help="scenarios to evaluate on"
    )
    p.add_argument("--episodes", type=int, default=100, help="held-out episodes per scenario")
    p.add_argument("--seed", type=int, default=5000, help="base seed (keep it apart from the training seeds)")
    p.add_argument("--weights", type=Path, default=None, help="GST weights (default: the shipped ones)")
    p.add_argument("--out", type=Path, default=None, help="JSON file for the table")
    args = p.parse_args(argv)
    try:
        if args.episodes <= 0:
            raise ValueError(f"--episodes must be positive, got {args.episodes}")
        scenarios = [get_scenario(s) for s in args.scenario]
        from conformal.gst import GSTPredictor

        gst = GSTPredictor.load(args.weights) if args.weights else GSTPredictor.pretrained()
    except (ValueError, ConfigError, FileNotFoundError) as err:
        print(f"gst-eval: error: {err}", file=sys.stderr)
        return 2
    console = Console() if Console().is_terminal else Console(width=150)
    table = Table(
        title=f"ADE / FDE (m) on held-out episodes (seed {args.seed}, {args.episodes} per scenario)",
        title_justify="left",
    )
    for column in ("scenario", "tracks", "GST ADE", "CV ADE", "ADE gain", "GST FDE", "CV FDE", "FDE gain"):
        table.add_column(column, justify="right")
    rows = []
    for scenario in scenarios:
        data = collect(scenario, args.episodes, args.seed)
        g_ade, g_fde = displacement_errors(gst, data, scenario.config.dt)
        c_ade, c_fde = displacement_errors(ConstantVelocityPredictor(), data, scenario.config.dt)
        row = {
            "scenario": scenario.name,
            "tracks": int(len(g_ade)),
            "gst_ade": float(g_ade.mean()),
            "cv_ade": float(c_ade.mean()),
            "gst_fde": float(g_fde.mean()),
            "cv_fde": float(c_fde.mean()),
        }
        row["ade_gain"] = 1 - row["gst_ade"] / row["cv_ade"]
        row["fde_gain"] = 1 - row["gst_fde"] / row["cv_fde"]
        rows.append(row)
        table.add_row(
            row["scenario"],
            str(row["tracks"]),
            f"{row['gst_ade']:.4f}",
            f"{row['cv_ade']:.4f}",
            f"{100 * row['ade_gain']:.1f}%",
            f"{row['gst_fde']:.4f}",
            f"{row['cv_fde']:.4f}",
            f"{100 * row['fde_gain']:.1f}%",
        )
    console.print(table)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(args.out, json.dumps({"seed": args.seed, "episodes": args.episodes, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

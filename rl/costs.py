"""Where a learned policy's episode cost comes from: episodes of the deterministic policy in its own
training environment, the cost split by how each episode ended.

    python -m rl.costs ours-cv ours-cv-bc ours-cv-26m-anneal [--episodes 320] [--seed 123]
    python -m rl.costs runs/train/ours-cv-bc/policy.pt

The Lagrangian constrains the mean episode cost; this shows whether that cost is paid in collisions or in
the close passes of episodes that succeed, which is what a larger multiplier presses on first.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from sim.world import OUTCOMES, RUNNING

ENDINGS = [(code, name) for code, name in enumerate(OUTCOMES) if code != RUNNING]
"""How an episode can end: (outcome code, name), from the world's own table."""


def cost_breakdown(results: list[tuple[int, float]], limit: float) -> dict:
    """Per outcome: episodes, their mean cost, their share of all the cost, and the share of them above
    ``limit``; plus the totals. ``results``: (outcome, episode cost) pairs."""
    outcomes = np.array([r[0] for r in results])
    costs = np.array([r[1] for r in results], dtype=float)
    total = costs.sum()
    out = {"episodes": len(costs), "mean_cost": float(costs.mean()) if len(costs) else float("nan")}
    for code, name in ENDINGS:
        mine = costs[outcomes == code]
        out[name] = {
            "episodes": len(mine),
            "rate": len(mine) / len(costs) if len(costs) else float("nan"),
            "mean_cost": float(mine.mean()) if len(mine) else float("nan"),
            "share_of_cost": float(mine.sum() / total) if total > 0 else float("nan"),
            "above_limit": float(np.mean(mine > limit)) if len(mine) else float("nan"),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rl.costs", description=__doc__.split("\n\n")[0])
    parser.add_argument("policies", nargs="+", metavar="METHOD|PATH", help="shipped method names or policy files")
    parser.add_argument("--episodes", type=int, default=320)
    parser.add_argument("--seed", type=int, default=123)
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    import torch

    from .policy import LoadedPolicy, policy_file
    from .ppo_lag import TrainFileError, policy_episodes

    torch.set_num_threads(1)
    loaded = {}
    for name in args.policies:
        try:
            loaded[name] = LoadedPolicy.load(policy_file(name))
        except (FileNotFoundError, TrainFileError) as err:
            print(f"rl.costs: {err}", file=sys.stderr)
            return 2
    print("| policy | episodes | mean cost | limit | outcome: rate, mean cost, share of all cost, above the limit |")
    print("|---|---|---|---|---|")
    for name, policy in loaded.items():
        config = policy.config
        split = cost_breakdown(policy_episodes(policy.net, config.env, args.episodes, args.seed), config.cost_limit)
        parts = [
            f"{outcome} {split[outcome]['rate']:.1%}, {split[outcome]['mean_cost']:.2f}, "
            f"{split[outcome]['share_of_cost']:.0%}, {split[outcome]['above_limit']:.0%}"
            for _, outcome in ENDINGS
            if split[outcome]["episodes"]
        ]
        print(
            f"| {name} | {split['episodes']} | {split['mean_cost']:.2f} | {config.cost_limit:g} | {'; '.join(parts)} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

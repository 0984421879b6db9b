"""Average the weights of policies along one training run into a new policy (stochastic weight averaging).

    python -m rl.average ours-gst-bc-30m-swa ours-gst-bc-26m-anneal ours-gst-bc-28m-anneal ours-gst-bc-30m-anneal

Each member is a shipped policy's name or a folder holding a ``policy.pt`` (a policy or a ``train`` run). The
members must share the network and everything the observation depends on; they are meant to be the ends of
the learning-rate cycles of one run (each resumed from the last with its rates re-raised and annealed to 0
again), whose weights lie close together, as in SWA (Izmailov et al., 2018). The new policy's ``policy.pt``
holds the mean of the members' parameters, and the last member's configuration, step count and training
clock (the budget behind the whole run); ``config.json`` is the last member's and ``COMMAND.md`` names the
members (their learning curves stay in their own folders). ``evaluate --method <name>`` then runs it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from common import atomic_output, write_atomic

from .policy import POLICY_DIR
from .ship import ShipError, check_policy_name, read_policy_file

EXIT_BAD_INPUT = 2
SCHEDULE_KEYS = ("total_steps", "anneal_lr", "anneal_from_step")
"""Configuration keys the members may differ in: how long each trained and when its rates fell."""


class AverageError(ShipError):
    """Members that cannot be averaged (missing, different networks or observations, too few)."""


def member_folder(member: str, policies: Path = POLICY_DIR) -> Path:
    """The folder of ``member``: a shipped policy's name, or a folder holding a ``policy.pt``."""
    for folder in (Path(member), Path(policies) / member):
        if (folder / "policy.pt").is_file():
            return folder
    raise AverageError(f"{member!r} is neither a folder with a policy.pt nor a shipped policy")


def average_payloads(payloads: list[dict], names: list[str]) -> dict:
    """The payload of the mean policy: every parameter averaged (in float64, stored in its own dtype), the
    last member's network, configuration, steps and training clock, and the members' names."""
    if len(payloads) < 2:
        raise AverageError(f"averaging needs at least two policies, got {len(payloads)}")
    first, last = payloads[0], payloads[-1]
    for name, payload in zip(names[1:], payloads[1:], strict=True):
        if payload["network"] != first["network"]:
            raise AverageError(
                f"{name!r} has another network than {names[0]!r}: {payload['network']} != {first['network']}"
            )
        differing = sorted(
            key
            for key in set(payload["config"]) | set(first["config"])
            if key not in SCHEDULE_KEYS and payload["config"].get(key) != first["config"].get(key)
        )
        if differing:
            raise AverageError(f"{name!r} and {names[0]!r} differ in {', '.join(differing)}: not one run's policies")
    state = first["state_dict"]
    mean = type(state)(
        (key, (sum(p["state_dict"][key].double() for p in payloads) / len(payloads)).to(value.dtype))
        for key, value in state.items()
    )
    return {**last, "state_dict": mean, "averaged_from": list(names)}


def command_markdown(name: str, title: str, command: str, names: list[str], payloads: list[dict]) -> str:
    """COMMAND.md of an averaged policy: the command, the members, the budget behind them."""
    last = payloads[-1]
    lines = [f"# {name}: {title}", "", "Made with:", "", f"`{command}`", ""]
    lines.append("- The mean of the parameters of (each member's own COMMAND.md says how it was trained):")
    lines += [
        f"  - `{member}`: {int(p['steps']):,} environment steps" for member, p in zip(names, payloads, strict=True)
    ]
    lines.append(
        f"- Budget: the last member's, {int(last['steps']):,} environment steps and "
        f"{float(last['seconds']) / 3600:.2f} h of training (the run's own clock); the averaging adds no training."
    )
    lines.append(
        f"- Configuration: the last member's (`config.json` beside this file); learning curve: `history.jsonl` "
        f"in `{names[-1]}`'s folder (`python -m rl.curves` draws it)."
    )
    lines.append(
        f"- Full evaluation: `evaluate --method {name} --scenario default rushing sf groups`, or "
        "`evaluate --suite paper` (docs/results.md)."
    )
    return "\n".join(lines) + "\n"


def average(
    name: str, members: list[str], title: str = "", dest: Path = POLICY_DIR, policies: Path = POLICY_DIR
) -> Path:
    """Write the mean policy of ``members`` to ``dest/name`` (``title``: COMMAND.md's heading, by default
    naming the members); returns its folder."""
    import torch

    check_policy_name(name)
    folders = [member_folder(member, policies) for member in members]
    payloads = [read_policy_file(folder / "policy.pt") for folder in folders]
    payload = average_payloads(payloads, list(members))
    command = f"python -m rl.average {name} {' '.join(members)}" + (f" --title {json.dumps(title)}" if title else "")
    title = title or f"the mean of the weights of {', '.join(members[:-1])} and {members[-1]}"
    folder = Path(dest) / name
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_output(folder / "policy.pt") as tmp:
        torch.save(payload, tmp)
    write_atomic(folder / "config.json", json.dumps(payload["config"], indent=2) + "\n")
    write_atomic(folder / "COMMAND.md", command_markdown(name, title, command, list(members), payloads))
    return folder


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rl.average", description=__doc__.split("\n\n")[0])
    parser.add_argument("name", help="the new policy's name (the method evaluate runs it as)")
    parser.add_argument(
        "members", nargs="+", help="shipped policy names or folders with a policy.pt, in training order"
    )
    parser.add_argument("--title", default="", help="one line: what the policy is (default: names the members)")
    parser.add_argument("--dest", default=str(POLICY_DIR), help="where policies live")
    args = parser.parse_args(argv)
    try:
        folder = average(args.name, args.members, args.title, Path(args.dest))
    except ShipError as err:
        print(f"average: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"averaged {', '.join(args.members)} into {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

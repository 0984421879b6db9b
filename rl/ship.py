"""Ship a finished ``train`` run as a policy of the package: ``rl/policies/<name>``.

    python -m rl.ship runs/train/ours-gst ours-gst --title "PPO-Lagrangian, radii, GST predictions"

Copies the run's ``policy.pt``, ``config.json`` and ``history.jsonl`` and writes ``COMMAND.md``, the
policy's provenance drawn from the run itself: the command that started it (recorded in ``train.log``,
or given with ``--command`` for runs started before it was recorded), every resume, the step budget,
the training clock, the last periodic evaluation and the last iterations' cost against the limit and
λ. ``evaluate --method <name>`` then runs it. A run that has not finished is refused: every shipped
policy has the whole budget behind it.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common import atomic_output, write_atomic

from .curves import read_history
from .policy import POLICY_DIR

EXIT_BAD_INPUT = 2
TAIL_ITERATIONS = 20
"""The training episodes summarised in COMMAND.md: those of the run's last iterations."""

_START = re.compile(r"^(started|resumed) (\S+) at step (\d+)(?: \(command: (.*)\))?: ")
_FINISH = re.compile(r"^finished at step (\d+) in ([\d.]+) h")


class ShipError(ValueError):
    """A run that cannot be shipped (not finished, files missing, no command known)."""


def read_policy_file(path: Path) -> dict:
    """The payload of a policy.pt written by train; :class:`ShipError` naming the file if it is damaged or
    of another kind (a truncated copy, a Git LFS pointer), not a traceback from torch."""
    from .ppo_lag import TrainFileError, load_train_file

    try:
        return load_train_file(path, keys=("state_dict",))
    except TrainFileError as err:
        raise ShipError(str(err)) from None


@dataclass(frozen=True)
class RunLog:
    """What ``train.log`` says about a run's invocations."""

    command: str | None  # the command that started the run, when train recorded it
    resumes: list[tuple[int, str | None]]  # (step, command when recorded) of every resume
    finished_step: int | None  # the step of the last "finished" line after the last start or resume

    @property
    def resumed_at(self) -> list[int]:
        return [step for step, _ in self.resumes]


def read_run_log(path: Path) -> RunLog:
    """Parse the start, resume and finish lines of a run's ``train.log``."""
    command, resumes, finished = None, [], None
    for line in path.read_text().splitlines():
        start = _START.match(line)
        if start:
            kind, _, step, recorded = start.groups()
            # logs written before train said "resumed" for a resume at step 0 (after a warm start) say "started"
            if kind == "started" and not (recorded and "--resume" in recorded.split()):
                command = recorded
            else:
                resumes.append((int(step), recorded))
            finished = None  # a later invocation reopens the run
            continue
        finish = _FINISH.match(line)
        if finish:
            finished = int(finish.group(1))
    return RunLog(command=command, resumes=resumes, finished_step=finished)


def check_policy_name(name: str) -> None:
    """Raise :class:`ShipError` unless ``name`` can name a policy (its folder and its method)."""
    if not re.fullmatch(r"[a-z0-9][a-z0-9.+_-]*", name):
        raise ShipError(f"policy name {name!r}: use lower-case letters, digits and . + _ -")


def ship(
    run: Path, name: str, title: str, about: str = "", command: str | None = None, dest: Path = POLICY_DIR
) -> Path:
    """Copy the finished run ``run`` to ``dest/name`` with its COMMAND.md; returns the policy folder."""
    run = Path(run)
    check_policy_name(name)
    for required in ("policy.pt", "config.json", "history.jsonl", "train.log"):
        if not (run / required).is_file():
            raise ShipError(f"{str(run)!r} has no {required}; is it a train run directory?")
    log = read_run_log(run / "train.log")
    payload = read_policy_file(run / "policy.pt")
    config = json.loads((run / "config.json").read_text())
    if log.finished_step is None or payload["steps"] < config["total_steps"] - config["num_envs"] * config["num_steps"]:
        raise ShipError(
            f"{str(run)!r} has not finished ({payload['steps']:,} of {config['total_steps']:,} steps); "
            f"train --resume {run} first"
        )
    command = command or log.command
    if command is None:
        raise ShipError(f"{str(run)!r}: train.log does not record the starting command; give it with --command")
    history = read_history(run)
    text = command_markdown(name, title, about, command, log, payload, config, history)
    folder = Path(dest) / name
    folder.mkdir(parents=True, exist_ok=True)
    for file in ("policy.pt", "config.json", "history.jsonl"):
        with atomic_output(folder / file) as tmp:
            shutil.copyfile(run / file, tmp)
    write_atomic(folder / "COMMAND.md", text)
    return folder


def command_markdown(
    name: str, title: str, about: str, command: str, log: RunLog, payload: dict, config: dict, history: list[dict]
) -> str:
    """COMMAND.md: how the policy was trained, and what its training log says about it."""
    steps, hours = int(payload["steps"]), float(payload["seconds"]) / 3600
    iterations = steps // (config["num_envs"] * config["num_steps"])
    tail = history[-TAIL_ITERATIONS:]
    evals = [row for row in history if "eval_success_rate" in row]
    lines = [f"# {name}: {title}", ""]
    if about:
        lines += [about.strip(), ""]
    lines += ["Trained from scratch with:" if not config["bc"]["rounds"] else "Trained with:", "", f"`{command}`", ""]
    budget = (
        f"- Budget: {steps:,} environment steps ({iterations:,} iterations of {config['num_envs']} envs x "
        f"{config['num_steps']} steps), {hours:.2f} h of training (the run's own clock, "
        f"torch threads: {config['torch_threads']}), about {steps / max(payload['seconds'], 1e-9):,.0f} env-steps/s."
    )
    lines.append(budget)
    if log.resumed_at:
        at = ", ".join(f"{step:,}" for step in log.resumed_at)
        times = {1: "once", 2: "twice"}.get(len(log.resumed_at), f"{len(log.resumed_at)} times")
        lines.append(
            f"- Stopped and resumed {times} (at step{'s' if len(log.resumed_at) > 1 else ''} {at}) with "
            "`train --resume`; a resumed run continues the same curve (tested)."
        )
        for step, resumed in log.resumes:
            if resumed and "--set" in resumed.split():
                lines.append(f"- Resumed at step {step:,} with new settings: `{resumed}`.")
    lines.append(
        "- Configuration: `config.json` beside this file. Learning curve: `history.jsonl` (one row per "
        "iteration); `python -m rl.curves` draws it."
    )
    if evals:
        last = evals[-1]
        lines.append(
            f"- Last periodic evaluation (deterministic policy): SR {last['eval_success_rate']:.2f}, "
            f"CR {last['eval_collision_rate']:.2f}, mean episode cost {last['eval_cost']:.2f}."
        )
    if tail:
        sr = np.mean([row.get("success_rate", np.nan) for row in tail])
        cost = np.mean([row.get("episode_cost", np.nan) for row in tail])
        constraint = (
            f"against the limit {config['cost_limit']}, λ {np.mean([row['lambda'] for row in tail]):.2f}"
            if config["lagrangian"]
            else "(no Lagrangian: λ stays 0)"
        )
        lines.append(
            f"- Training episodes over the last {len(tail)} iterations: SR {sr:.2f}, episode cost {cost:.2f} "
            f"{constraint}."
        )
    lines.append(
        f"- Full evaluation: `evaluate --method {name} --scenario default rushing sf groups`, or "
        "`evaluate --suite paper` (docs/results.md)."
    )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rl.ship", description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="the finished train run directory")
    parser.add_argument("name", help="the policy's name (the method evaluate runs it as)")
    parser.add_argument("--title", required=True, help="one line: what the policy is")
    parser.add_argument("--about", default="", help="a paragraph on how it differs from the other policies")
    parser.add_argument("--command", default=None, help="the starting command, for runs whose log lacks it")
    parser.add_argument("--dest", default=str(POLICY_DIR), help="where policies live")
    args = parser.parse_args(argv)
    try:
        folder = ship(Path(args.run), args.name, args.title, args.about, args.command, Path(args.dest))
    except ShipError as err:
        print(f"ship: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"shipped {args.run} as {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

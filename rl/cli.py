"""``train``: train a learned method with PPO-Lagrangian, resumable, with TensorBoard logs.

    train --method ours-cv --out runs/train/ours-cv
    train --method ours-cv --set cost_limit=0.8 seed=1 --out runs/train/ours-cv-limit0.8
    train --config my_run.yaml --out runs/train/mine
    train --resume runs/train/ours-cv          # after a kill: continues the same run
    train --resume runs/train/ours-cv --set total_steps=20000000   # a finished run, trained further
    train --resume DIR --set anneal_lr=true anneal_from_step=N total_steps=M   # ... with the rates decaying from N
    train --resume DIR --set lambda_lr=0.003   # go on with a faster multiplier (copy DIR first to fork it)

Writes into ``--out``: ``config.json`` (the resolved configuration), ``checkpoint.pt`` (every
``checkpoint_minutes`` and at the end), ``policy.pt`` (the weights ``evaluate --method rl --checkpoint``
runs), ``history.jsonl`` (one line per iteration), ``train.log`` and TensorBoard event files.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from pathlib import Path

import yaml

from common import MissingExtraError, require, version
from common.config import load_yaml
from common.files import write_atomic
from common.stopping import init_ray_keeping_signals, stop_requests

from .config import PRESETS_TRAIN, RESUME_SETTINGS, TrainConfig
from .env import RLConfigError
from .methods import METHOD_PRESETS

EXIT_BAD_INPUT = 2
EXIT_STOPPED = 130
"""A run stopped by SIGINT or SIGTERM after checkpointing (``train --resume`` goes on)."""


def parse_value(text: str):
    """A ``--set`` value: YAML scalars (numbers, ``3e-5`` included, true/false, null, lists) or a plain string."""
    try:
        return load_yaml(text)
    except yaml.YAMLError:
        return text


def nested(assignments: list[str]) -> dict:
    """``["env.predictor=gst", "seed=1"]`` -> ``{"env": {"predictor": "gst"}, "seed": 1}``."""
    out: dict = {}
    for item in assignments:
        if "=" not in item:
            raise RLConfigError(f"--set expects KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        node = out
        *parents, leaf = key.strip().split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = parse_value(value)
    return out


def merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for key, value in extra.items():
        out[key] = merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def build_config(method: str | None, preset: str, config_file: str | None, assignments: list[str]) -> TrainConfig:
    """Method preset, then hyperparameter preset, then the file, then ``--set`` (later wins)."""
    from common.config import ConfigError, apply_overrides

    overrides: dict = {}
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise RLConfigError(f"config file {str(path)!r} does not exist")
        try:
            data = load_yaml(path.read_text())
        except yaml.YAMLError as err:
            raise RLConfigError(f"config file {str(path)!r} is not valid YAML: {err}") from None
        if not isinstance(data, dict) or not data:
            raise RLConfigError(f"config file {str(path)!r} must hold a non-empty mapping of TrainConfig fields")
        overrides = data
    extra = nested(assignments)
    method = method or extra.get("method") or overrides.get("method") or "ours-cv"
    if method not in METHOD_PRESETS:
        raise RLConfigError(f"unknown method {method!r}; trainable: {', '.join(METHOD_PRESETS)}")
    if preset not in PRESETS_TRAIN:
        raise RLConfigError(f"unknown preset {preset!r}; available: {', '.join(PRESETS_TRAIN)}")
    data = merge(merge(merge({**METHOD_PRESETS[method], "method": method}, PRESETS_TRAIN[preset]), overrides), extra)
    try:
        return apply_overrides(TrainConfig(), data)
    except (ConfigError, ValueError) as err:
        raise RLConfigError(str(err)) from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="train",
        description="Train a learned crowd-navigation policy (PPO-Lagrangian).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=version())
    parser.add_argument(
        "--method",
        choices=sorted(METHOD_PRESETS),
        default=None,
        help="learned method to train (default: ours-cv, or the config file's)",
    )
    parser.add_argument(
        "--preset",
        default="cpu",
        choices=sorted(PRESETS_TRAIN),
        help="hyperparameter preset: cpu (this machine's defaults) or paper (the authors')",
    )
    parser.add_argument("--config", default=None, help="YAML file of TrainConfig fields")
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="override any TrainConfig field, nested with dots (env.predictor=gst); with --resume only "
        "total_steps=N (train a run further), anneal_lr and anneal_from_step (fine-tune it), lambda_lr (λ's step)",
    )
    parser.add_argument("--out", default=None, help="run directory (required unless --resume)")
    parser.add_argument("--resume", default=None, metavar="DIR", help="continue the run saved in DIR")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads (default: the config's torch_threads); an execution setting, not a "
        "hyperparameter: also applies on --resume; 1, the default, already keeps two cores busy",
    )
    parser.add_argument(
        "--sweep",
        nargs="+",
        default=None,
        metavar="KEY=V1,V2",
        help="train every combination (cost_limit=0.4,0.8,1.2 seed=0,1), one run directory each "
        "under --out; rerunning the command resumes every run that is not finished",
    )
    parser.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="--sweep: one run after the other here, or each run a Ray task ([ray] extra)",
    )
    parser.add_argument("--address", default=None, help="--backend ray: a running cluster (default: a local one)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (log lines only)")
    args = parser.parse_args(argv)
    try:
        require("rl", "train")
    except MissingExtraError as err:
        print(f"train: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    command = shlex.join(["train", *(sys.argv[1:] if argv is None else argv)])
    if args.sweep is not None:
        return _sweep_main(args, command)
    try:
        if args.resume is not None:
            if not (Path(args.resume) / "checkpoint.pt").is_file():
                started = (Path(args.resume) / "train.log").is_file()  # a warm start stopped: nothing saved yet
                hint = "; the run there stopped before its first checkpoint: start it again with its train command"
                raise RLConfigError(f"--resume {args.resume!r}: no checkpoint.pt there{hint if started else ''}")
            out = Path(args.resume)
            config = None
            changes = resume_changes(out, args.set)
        else:
            changes = {}
            if args.out is None:
                raise RLConfigError("--out is required (or --resume DIR)")
            config = build_config(args.method, args.preset, args.config, args.set)
            _check_scenario(config.env.scenario)
            if config.bc.rounds:
                require("mpc", "train with bc.rounds > 0 (the MPC is the warm start's teacher)")
            out = Path(args.out)
            if (out / "checkpoint.pt").exists():
                raise RLConfigError(f"{str(out)!r} already holds a run; use --resume {str(out)!r} or another --out")
        if args.threads is not None and args.threads < 1:
            raise RLConfigError(f"--threads must be >= 1, got {args.threads}")
    except (RLConfigError, MissingExtraError) as err:
        print(f"train: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return _train(config, out, args.threads, changes, command=command)


def _check_scenario(name: str) -> None:
    """The training scenario must load here; checked by ``train`` only, so a policy trained on a scenario
    file still loads where that file is absent."""
    from sim.scenario import ScenarioError, get_scenario

    try:
        get_scenario(name)
    except ScenarioError as err:
        raise RLConfigError(f"env.scenario: {err}") from None


def resume_changes(run: Path, assignments: list[str]) -> dict:
    """The settings ``--set`` may change on ``--resume``: the budget (to train a finished run further), the
    learning-rate schedule (to fine-tune it) and λ's step size (to fork a run with a faster or slower
    multiplier), checked against the run's own config."""
    from common.config import ConfigError

    from .ppo_lag import config_from_dict

    changes = nested(assignments)
    refused = sorted(set(changes) - set(RESUME_SETTINGS))
    if refused:
        raise RLConfigError(
            f"--resume keeps the run's settings; only {', '.join(RESUME_SETTINGS)} may change, got {refused[0]!r}"
        )
    if changes:
        if not (run / "config.json").is_file():
            raise RLConfigError(f"--resume {str(run)!r}: no config.json there")
        saved = json.loads((run / "config.json").read_text())
        try:
            config_from_dict({**saved, **changes})
        except (ConfigError, ValueError) as err:
            raise RLConfigError(str(err)) from None
    return changes


def sweep_runs(
    method: str | None, preset: str, config_file: str | None, assignments: list[str], sweep: list[str]
) -> list[tuple[str, TrainConfig]]:
    """Every combination of the swept values: (run name, config), names like ``ours-cv__cost_limit=0.8``."""
    import itertools

    axes = []
    for item in sweep:
        key, sep, values = item.partition("=")
        if not sep or not key or not values:
            raise RLConfigError(f"--sweep expects KEY=V1,V2,..., got {item!r}")
        axes.append([(key, v) for v in values.split(",")])
    runs = []
    for combination in itertools.product(*axes):
        extra = [f"{k}={v}" for k, v in combination]
        config = build_config(method, preset, config_file, assignments + extra)
        name = "__".join([config.method] + [f"{k}={v}" for k, v in combination])
        runs.append((name, config))
    return runs


def _sweep_main(args, command: str) -> int:
    try:
        if args.out is None:
            raise RLConfigError("--sweep needs --out (the directory the runs go under)")
        runs = sweep_runs(args.method, args.preset, args.config, args.set, args.sweep)
        if args.backend == "ray":
            require("ray", "train --backend ray")
    except (RLConfigError, MissingExtraError) as err:
        print(f"train: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    root = Path(args.out)
    root.mkdir(parents=True, exist_ok=True)
    print(f"{len(runs)} runs under {root}: {', '.join(name for name, _ in runs)}")
    if args.backend == "local":
        codes = []
        for name, config in runs:
            resuming = (root / name / "checkpoint.pt").is_file()
            codes.append(_train(None if resuming else config, root / name, args.threads, command=command))
            if codes[-1] == EXIT_STOPPED:  # a stop request stops the sweep, not only the run it came in
                print("train: stopped; the same command resumes the sweep", file=sys.stderr)
                break
        return max(codes)
    import ray

    with stop_requests() as stop_requested:
        init_ray_keeping_signals(
            address=args.address,
            ignore_reinit_error=True,
            **({} if args.address else {"include_dashboard": False}),
        )
        threads = args.threads or 1
        task = ray.remote(num_cpus=threads, max_retries=2)(_sweep_task)
        refs = {task.remote(config, str(root / name), threads, command): name for name, config in runs}
        codes, cancelled = [], False
        try:
            while refs:
                if stop_requested() and not cancelled:
                    # Ray's cancel calls a running task's SIGINT handler, _train's: each run stops after its
                    # current iteration and checkpoints; a run not started yet is dropped
                    print("train: stopping: each run checkpoints after its current iteration", file=sys.stderr)
                    for ref in refs:
                        ray.cancel(ref)
                    cancelled = True
                done, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
                for ref in done:
                    name = refs.pop(ref)
                    try:
                        codes.append(ray.get(ref))
                    except ray.exceptions.TaskCancelledError:
                        codes.append(EXIT_STOPPED)
                    ended = {0: "finished", EXIT_STOPPED: "stopped"}.get(codes[-1], "failed")
                    print(f"{name}: {ended} (exit {codes[-1]})")
        finally:
            ray.shutdown()
    if cancelled:
        print("train: stopped; the same command resumes every run from its checkpoint", file=sys.stderr)
        return EXIT_STOPPED
    return max(codes) if codes else 0


def _sweep_task(config: TrainConfig, out: str, threads: int, command: str | None = None) -> int:
    """One sweep run on a Ray worker: resumes its own checkpoint if it has one (a retried task too)."""
    path = Path(out)
    return _train(None if (path / "checkpoint.pt").is_file() else config, path, threads, command=command)


def _train(
    config: TrainConfig | None,
    out: Path,
    threads: int | None = None,
    changes: dict | None = None,
    command: str | None = None,
) -> int:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from .bc import WarmStartStopped
    from .ppo_lag import Trainer, TrainFileError, config_to_dict

    out.mkdir(parents=True, exist_ok=True)
    log_file = (out / "train.log").open("a")

    def log(line: str) -> None:
        log_file.write(line + "\n")
        log_file.flush()

    if config is not None and threads is not None:
        config = dataclasses.replace(config, torch_threads=threads)
    if config is None:
        try:
            trainer = Trainer.resume(out, log=log, threads=threads, changes=changes)
        except TrainFileError as err:
            print(f"train: error: --resume: {err}", file=sys.stderr)
            return EXIT_BAD_INPUT
    else:
        try:
            trainer = Trainer(config, out, log=log)
        except TrainFileError as err:
            print(f"train: error: {err}", file=sys.stderr)
            return EXIT_BAD_INPUT
    resumed = config is None  # a resume at step 0 too (a run stopped after its warm start)
    config = trainer.config
    if not resumed or changes or not (out / "config.json").exists():  # a fresh start replaces a stopped one's
        write_atomic(out / "config.json", json.dumps(config_to_dict(config), indent=2) + "\n")
    writer = _tensorboard(out, trainer.global_step)
    log(
        f"{'resumed' if resumed else 'started'} {config.method} at step {trainer.global_step}"
        f"{f' (command: {command})' if command else ''}: "
        f"{json.dumps(dataclasses.asdict(config))}"
    )
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    total = config.iterations * config.batch_size
    with stop_requests() as stop_requested, Progress(*columns, disable=not sys.stderr.isatty()) as bar:
        task = bar.add_task(config.method, total=total, completed=trainer.global_step, status="")

        def progress(step: int, total_steps: int, row: dict) -> None:
            status = (
                f"{row['sps']:.0f} sps  SR {row.get('success_rate', float('nan')):.2f}  "
                f"cost {row.get('episode_cost', float('nan')):.2f}  lambda {row['lambda']:.2f}"
            )
            bar.update(task, completed=step, status=status)
            if row["iteration"] % config.log_every == 0:
                log(json.dumps({k: (round(v, 5) if isinstance(v, float) else v) for k, v in row.items()}))

        try:
            trainer.run(progress=progress, stop=stop_requested, writer=writer)
        except WarmStartStopped as stopped:
            again = f"start it again with {command}" if command else "start it again with its train command"
            line = (
                f"stopped during the behaviour-cloning warm start ({stopped.finished_rounds} of {stopped.rounds} "
                f"rounds done), before the run's first checkpoint: nothing to resume; {again}"
            )
            log(line)
            print(f"train: {line}", file=sys.stderr)
            return EXIT_STOPPED
        except KeyboardInterrupt:
            log(f"stopped at step {trainer.global_step}; resume with: train --resume {out}")
            print(f"train: stopped at step {trainer.global_step}; resume with: train --resume {out}", file=sys.stderr)
            return EXIT_STOPPED
        finally:
            if writer is not None:
                writer.close()
    log(f"finished at step {trainer.global_step} in {trainer.elapsed / 3600:.2f} h of training")
    return 0


def _tensorboard(out: Path, step: int):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is in the [rl] extra; training works without it
        return None
    return SummaryWriter(str(out / "tensorboard"), purge_step=step or None)


if __name__ == "__main__":
    sys.exit(main())

"""``evaluate``: run methods x scenarios x seeds, print the paper's tables, write JSON/CSV/episode logs.

Example::

    evaluate --method orca sf --scenario default rushing sf groups --episodes 250 --seeds 0 1 2 3 4 \\
        --workers 2 --out runs/baselines

Files in ``--out``: ``run.json`` (what was asked, scenario configs, version), ``episodes.jsonl`` (one line
per finished episode, appended as they finish), ``summary.json``, ``summary.csv`` and ``summary.md`` (written
at the end; fixed by the seeds alone, whatever ``--workers``), ``timing.json`` (solve times, which depend on
the machine), ``trajectories/*.npz`` (``--save-trajectories``) and ``renders/*.{png,gif,mp4}`` (``--render K``).

Exit status: 0 done; 2 bad input (one line on stderr, before anything is written); 3 done, but a method's
MPC failed to solve on more than ``--max-failure-rate`` of its steps (a warning names it); 1 a worker
crashed; 130 interrupted. An interrupted run keeps every finished episode; rerun the same command with
``--resume`` to continue.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

from common import version
from common.cli import plain
from common.stopping import stop_requests
from sim.config import ConfigError
from sim.scenario import Scenario, builtin_scenarios, get_scenario, with_settings_added

from .methods import (
    FALLBACK_SUFFIX,
    LEARNED,
    METHODS,
    MPC_DEFAULTS,
    UnknownMethodError,
    check_method,
    fallback_settings,
    is_learned,
    required_extras,
    train_command,
)
from .predictors import MPC_PREDICTORS, PREDICTORS
from .records import (
    EPISODES_FILE,
    RUN_FILE,
    SUMMARY_CSV,
    SUMMARY_JSON,
    SUMMARY_MD,
    TIMING_JSON,
    EpisodeLog,
    RunLock,
    episode_key,
    episode_line,
    write_atomic,
)
from .results import failure_rates, summarize, summary_csv, summary_json, summary_markdown, tables, timing
from .runner import Job, Outputs, WorkerError, run_jobs
from .suite import SUITES, archive_dir, cross_cells, restore_run, shipped, suite_methods

EXIT_USAGE = 2
EXIT_SOLVER_FAILURES = 3


class UsageError(Exception):
    """Bad input: reported as one line on stderr, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not argparse's usage dump
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="evaluate",
        description=plain(__doc__.split("\n\n")[0]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=version())
    p.add_argument(
        "--method",
        nargs="+",
        metavar="NAME",
        help=f"required unless --suite: one or more of {', '.join(sorted(METHODS))}; each also as "
        "NAME+fallback (the method under the conformal-MPC safety fallback, e.g. orca+fallback)",
    )
    p.add_argument(
        "--suite",
        choices=sorted(SUITES),
        default=None,
        help="a named suite instead of --method and --scenario: paper = every method (learned ones when "
        "their weights are shipped) x default rushing sf groups, 5 seeds x 250 episodes unless --episodes "
        "or --seeds say otherwise, then the results page --report with coverage, loop timing and (with "
        "--backend ray) worker scaling; output in runs/suite-NAME unless --out",
    )
    p.add_argument(
        "--report",
        type=Path,
        default=Path("docs/results.md"),
        help="--suite: the results page to write, figures in img/ beside it (default docs/results.md)",
    )
    p.add_argument(
        "--scenario",
        nargs="+",
        default=None,
        metavar="NAME|PATH",
        help=f"built-in ({', '.join(builtin_scenarios())}, any with +visible) or a YAML/TOML file (default: default)",
    )
    p.add_argument("--episodes", type=int, default=None, help="episodes per seed (default 100; --suite: its own)")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="base seeds (default 0; --suite: its own)")
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="worker processes (default 1); with --backend ray, the CPUs of a local Ray instance",
    )
    p.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local processes (default) or Ray tasks (the [ray] extra): same episodes, same summary",
    )
    p.add_argument(
        "--address",
        default=None,
        help="--backend ray: a running cluster (auto, ray://host:10001); default: start a local one",
    )
    p.add_argument(
        "--batch-size",
        type=int,
        default=32,
        help="environments stepped together per worker (default 32; results do not depend on it)",
    )
    p.add_argument("--out", type=Path, default=None, help="output directory (default runs/<timestamp>)")
    p.add_argument("--visible", action="store_true", help="make the robot visible to humans in every scenario")
    p.add_argument(
        "--predictor",
        choices=MPC_PREDICTORS,
        default=None,
        help="trajectory predictor of every MPC (and safety fallback); default: the method's own; truth: "
        "the crowd's true future, rolled out by the simulator (privileged: what perfect prediction buys)",
    )
    p.add_argument(
        "--policy-predictor",
        choices=PREDICTORS,
        default=None,
        help="trajectory predictor of every learned policy's observation (a cross-evaluation: a policy "
        "trained on CV predictions driven with GST's); default: the one each policy was trained with",
    )
    p.add_argument(
        "--batch-policies",
        action="store_true",
        help="run each learned policy (under +fallback too) for a worker's whole batch in one call a step: "
        "several times faster (GST policies most); the episodes still do not depend on --workers or "
        "--batch-size; they differ from the default one-scene calls in the last bits of each action (on the "
        "suite's 5,000 episodes of ours-gst-26m-anneal: the same outcomes and lengths, path lengths within cm)",
    )
    p.add_argument(
        "--dtaci-preset",
        choices=["default", "authors"],
        default="default",
        help="DtACI settings of every MPC and fallback: default (quantile loss, weighted-mean radius) "
        "or authors (eq. 4's loss, sampled expert, radii clipped to 1 m, streams kept across "
        "gaps in view); learned policies keep the settings they were trained with",
    )
    p.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        metavar="PATH",
        help="policy.pt or checkpoint.pt written by train, for --method rl (and rl+fallback)",
    )
    p.add_argument(
        "--mpc-option",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="MPC settings (planners.mpc.MPCConfig fields), e.g. horizon=10 margin=0.1 solver=clarabel",
    )
    p.add_argument(
        "--fallback-option",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="safety-fallback settings of every NAME+fallback method (planners.fallback.SafetyFallback "
        "fields: check_steps, stuck_steps, stuck_progress, takeover_steps, policy_guide), e.g. check_steps=6; "
        "under a learned policy the MPC follows its action (policy_guide=1) unless told otherwise",
    )
    p.add_argument("--save-trajectories", action="store_true", help="write one .npz per episode")
    p.add_argument(
        "--render",
        type=int,
        default=0,
        metavar="K",
        help="render the first K episodes of each seed (PNG, GIF, MP4; default 0)",
    )
    p.add_argument(
        "--max-failure-rate",
        type=float,
        default=0.01,
        metavar="RATE",
        help="warn and exit with status 3 when a method's MPC fails to solve on more than this share "
        "of its steps (default 0.01)",
    )
    p.add_argument(
        "--render-stride",
        type=int,
        default=1,
        metavar="K",
        help="animations keep every K-th step (default 1; 2 halves the GIF)",
    )
    p.add_argument("--render-colors", type=int, default=32, metavar="N", help="GIF palette size, 2-256 (default 32)")
    p.add_argument(
        "--render-fps",
        type=float,
        default=None,
        metavar="FPS",
        help="animation frame rate (default: real time, 4 frames per simulated second)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out: the same command, or one with methods added (only their episodes run)",
    )
    p.add_argument(
        "--rerun",
        nargs="+",
        metavar="METHOD",
        default=None,
        help="with --resume: drop these methods' episodes first, so they run again (after a change to their "
        "code or defaults; the other methods' episodes are kept)",
    )
    p.add_argument(
        "--rerun-scenario",
        nargs="+",
        metavar="SCENARIO",
        default=None,
        help="with --resume: drop every method's episodes of these scenarios first and run them again, with "
        "the scenario as it is now (after a change to its file or code; the run's description takes the new "
        "config, and the other scenarios' episodes are kept)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--list", action="store_true", help="list methods and scenarios, then exit")
    return p


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=5)
        return out.stdout.strip() if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def _provenance() -> dict:
    """Where the numbers come from: commit, whether the tree had uncommitted changes, package versions."""
    import platform
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    versions = {}
    for name in ("conformal-crowdnav", "numpy", "numba", "scipy", "osqp", "casadi", "qpsolvers", "torch", "gymnasium"):
        try:
            versions[name] = installed(name)
        except PackageNotFoundError:
            pass
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty": None if status is None else bool(status),
        "python": platform.python_version(),
        "machine": platform.platform(),
        "packages": versions,
    }


def _resolved_configs(methods: list[str], options: dict) -> dict:
    """The full MPC and DtACI configs the methods run with (not only the options given), and each
    ``+fallback`` method's fallback settings."""
    import dataclasses

    from .predictors import make_dtaci_config, make_mpc_config

    out = {"dtaci": dataclasses.asdict(make_dtaci_config(options))}
    try:
        out["mpc"] = dataclasses.asdict(make_mpc_config(options))
    except ValueError:
        pass
    fallbacks = [m for m in methods if m.endswith(FALLBACK_SUFFIX)]
    if fallbacks:
        out["fallback"] = {m: fallback_settings(m, options.get("fallback")) for m in fallbacks}
    return out


def _uses_mpc(method: str) -> bool:
    """Whether a method's episodes depend on the MPC's settings: it needs the MPC's extra (the MPCs, and
    every method under the fallback)."""
    return "mpc" in required_extras(method)


def method_mpc_settings(resolved: dict, method: str, mpc_options: dict) -> dict:
    """The settings ``method``'s MPC runs with, given the resolved defaults (a run.json's or today's): the
    method's own defaults on top (unless ``--mpc-option`` set them), less those its MPC never reads. A
    ``+fallback`` method's MPC is the plain one (an MPC it wraps reads no setting the plain one does not)."""
    from planners.mpc.problem import settings_in_use

    own = {k: v for k, v in MPC_DEFAULTS.get(method, {}).items() if k not in mpc_options}
    return settings_in_use({**resolved, **own})


def config_changes(
    previous: dict | None,
    current: dict,
    records: list[dict],
    mpc_options: dict | None = None,
    fallback_options: dict | None = None,
) -> list[str]:
    """``section.key: old -> new`` for each MPC, DtACI or fallback setting a resumed run's records were made
    with that today's code resolves differently. Only records that depend on a section count: DtACI's, every
    one; the MPC's, those of :func:`_uses_mpc`, each compared on the settings its method's MPC runs with
    (:func:`method_mpc_settings`; the methods are named); the fallback's, those of ``+fallback`` methods. A
    key the run did not record (an option added since) counts with the value runs had before it
    (``SETTINGS_ADDED``), else it cannot be compared; a ``+fallback`` method whose settings the run did not
    record ran with ``SETTINGS_BEFORE_RECORDING`` under its ``--fallback-option`` (``fallback_options``,
    today's), whatever the method."""
    current = json.loads(json.dumps(current))  # tuples as lists, as run.json holds them
    previous = previous or {}
    changes = []
    if records:
        before, values = previous.get("dtaci") or {}, current.get("dtaci") or {}
        changes += [f"dtaci.{key}: {old!r} -> {new!r}" for key, old, new in _differing(before, values)]
    mpc_methods = sorted({r["method"] for r in records if _uses_mpc(r["method"])})
    if mpc_methods:
        from planners.mpc.problem import SETTINGS_ADDED

        recorded = previous.get("mpc") or {}
        previous_mpc = {**SETTINGS_ADDED, **recorded} if recorded else {}
        compared = {
            m: (
                method_mpc_settings(previous_mpc, m, mpc_options or {}),
                method_mpc_settings(current.get("mpc") or {}, m, mpc_options or {}),
            )
            for m in mpc_methods
        }
        changes += _settings_changes("mpc", compared)
    fallback_methods = sorted({r["method"] for r in records if r["method"].endswith(FALLBACK_SUFFIX)})
    if fallback_methods:
        from planners.fallback import SETTINGS_BEFORE_RECORDING

        unrecorded = {**SETTINGS_BEFORE_RECORDING, **(fallback_options or {})}
        recorded, today = previous.get("fallback") or {}, current.get("fallback") or {}
        compared = {
            m: (recorded.get(m) or unrecorded, today.get(m) or fallback_settings(m, fallback_options))
            for m in fallback_methods
        }
        changes += _settings_changes("fallback", compared)
    return changes


def _differing(before: dict, values: dict) -> list[tuple[str, object, object]]:
    """(key, before, now) for each key both dicts hold with values that differ (compared canonically)."""
    return [
        (k, before[k], values[k])
        for k in sorted(set(before) & set(values))
        if _canonical(before[k]) != _canonical(values[k])
    ]


def _settings_changes(section: str, compared: dict[str, tuple[dict, dict]]) -> list[str]:
    """``section.key: old -> new (methods)`` for each setting whose value differs between the two dicts
    (before, now) of ``compared`` (method -> the two), the methods sharing one change named together."""
    changed: dict[tuple, list[str]] = {}
    for method, (before, values) in compared.items():
        for key, old, new in _differing(before, values):
            changed.setdefault((key, repr(old), repr(new)), []).append(method)
    return [f"{section}.{key}: {old} -> {new} ({', '.join(methods)})" for (key, old, new), methods in changed.items()]


def _check_resolved_configs(out: Path, current: dict, records: list[dict], options: dict) -> None:
    """Refuse a resume whose records were made with other MPC, DtACI or fallback settings than the code
    resolves now (a changed default would mix two configurations in one table); else record today's."""
    meta = json.loads((out / RUN_FILE).read_text())
    changes = config_changes(meta.get("resolved_configs"), current, records, options["mpc"], options.get("fallback"))
    if changes:
        raise UsageError(
            f"--resume: the records in {str(out)!r} were made with other settings than this code resolves "
            f"({'; '.join(changes)}); resuming would mix the two: check out the commit the run began with "
            "or start a new --out"
        )
    _update_run_file(out, lambda m: m.__setitem__("resolved_configs", current))


def _drop_records(
    out: Path, kept: list[dict], methods: list[str], scenarios: list[str], description: dict, dropped: int
) -> None:
    """``--rerun`` / ``--rerun-scenario``: the run's records without the ``dropped`` ones of ``methods`` and
    of ``scenarios`` (``kept``), written back atomically, and the drop entered in run.json (which methods or
    scenarios, how many episodes, when, at which commit); a rerun scenario's config in run.json becomes
    today's (``description``'s), which its new episodes run with."""
    write_atomic(out / EPISODES_FILE, "".join(episode_line(r) for r in kept))
    entry = {
        **({"methods": list(methods)} if methods else {}),
        **({"scenarios": list(scenarios)} if scenarios else {}),
        "episodes_dropped": dropped,
        "at": datetime.now(UTC).isoformat(timespec="seconds"),
        **_provenance(),
    }
    now = json.loads(json.dumps(description))  # tuples as lists, as run.json holds them
    scenario_now = {s["name"]: s for s in now["scenarios"]}
    cell_now = {(m, s["name"]): [m, s] for m, s in now["cross_cells"]}

    def change(meta: dict) -> None:
        meta.setdefault("reruns", []).append(entry)
        meta["scenarios"] = [scenario_now[s["name"]] if s["name"] in scenarios else s for s in meta["scenarios"]]
        meta["cross_cells"] = [
            cell_now[m, s["name"]] if s["name"] in scenarios else [m, s] for m, s in meta.get("cross_cells") or []
        ]

    _update_run_file(out, change)


def _check_writable(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=out, prefix=".write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise UsageError(f"cannot write to output directory {str(out)!r}: {err.strerror or err}") from None


def _apply_suite(args) -> list[str]:
    """Fill methods, scenarios, episodes and seeds from ``--suite`` (or the plain defaults); the learned
    methods a suite leaves out for want of shipped weights."""
    missing: list[str] = []
    args.cross = []
    if args.suite is not None:
        if args.method or args.scenario:
            raise UsageError("--suite chooses the methods and scenarios itself: leave out --method and --scenario")
        suite = SUITES[args.suite]
        args.method, missing = suite_methods(suite)
        args.cross = cross_cells(suite, args.method)
        args.scenario = list(suite.scenarios)
        args.episodes = suite.episodes if args.episodes is None else args.episodes
        args.seeds = list(suite.seeds) if args.seeds is None else args.seeds
        args.out = args.out or Path("runs") / f"suite-{suite.name}"
    args.scenario = args.scenario or ["default"]
    args.episodes = 100 if args.episodes is None else args.episodes
    args.seeds = [0] if args.seeds is None else args.seeds
    return missing


def _validate(args) -> tuple[list[str], list[Scenario]]:
    if not args.method:
        raise UsageError("--method is required (one or more of: " + ", ".join(sorted(METHODS)) + ")")
    for name in args.method:
        try:
            check_method(name)
        except UnknownMethodError as err:
            raise UsageError(str(err)) from None
    if len(set(args.method)) != len(args.method):
        raise UsageError(f"--method lists a method twice: {' '.join(args.method)}")
    if args.episodes <= 0:
        raise UsageError(f"--episodes must be positive, got {args.episodes}")
    if args.workers <= 0:
        raise UsageError(f"--workers must be positive, got {args.workers}")
    if args.rerun is not None:
        if not args.resume:
            raise UsageError("--rerun is for --resume: it drops methods' episodes from an existing run")
        for name in args.rerun:
            if name not in args.method:
                raise UsageError(f"--rerun {name!r} is not among the run's methods ({' '.join(args.method)})")
    if args.rerun_scenario is not None:
        if not args.resume:
            raise UsageError("--rerun-scenario is for --resume: it drops scenarios' episodes from an existing run")
        for name in args.rerun_scenario:
            if name not in args.scenario:
                raise UsageError(
                    f"--rerun-scenario {name!r} is not among the run's scenarios ({' '.join(args.scenario)})"
                )
    if args.address is not None and args.backend != "ray":
        raise UsageError("--address is for --backend ray")
    if args.backend == "ray":
        from common import MissingExtraError, require

        try:
            require("ray", "--backend ray")
        except MissingExtraError as err:
            raise UsageError(str(err)) from None
    if args.batch_size <= 0:
        raise UsageError(f"--batch-size must be positive, got {args.batch_size}")
    if args.render < 0:
        raise UsageError(f"--render must be >= 0, got {args.render}")
    if args.render_fps is not None and not 0 < args.render_fps <= 120:
        raise UsageError(f"--render-fps must lie in (0, 120], got {args.render_fps}")
    if args.render_stride < 1 or not 2 <= args.render_colors <= 256:
        raise UsageError(
            f"--render-stride must be >= 1 and --render-colors in [2, 256], got "
            f"{args.render_stride}, {args.render_colors}"
        )
    negative = [seed for seed in args.seeds if seed < 0]
    if negative:
        raise UsageError(f"--seeds must be >= 0, got {' '.join(map(str, negative))}")
    if not 0 <= args.max_failure_rate <= 1:
        raise UsageError(f"--max-failure-rate must lie in [0, 1], got {args.max_failure_rate}")
    if len(set(args.seeds)) != len(args.seeds):
        raise UsageError(f"--seeds lists a seed twice: {' '.join(map(str, args.seeds))}")
    scenarios = []
    for spec in args.scenario:
        try:
            scenarios.append(get_scenario(spec, visible=args.visible))
        except ConfigError as err:
            raise UsageError(str(err)) from None
    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        raise UsageError(f"two scenarios share a name: {' '.join(names)}")
    options = _method_options(args)
    from common import MissingExtraError, require

    for name in args.method:
        for extra in required_extras(name, options):
            try:
                require(extra, f"method {name}")
            except MissingExtraError as err:
                raise UsageError(str(err)) from None
    unshipped = [m for m in args.method if m.removesuffix(FALLBACK_SUFFIX) in LEARNED and not shipped(m)]
    if unshipped:
        first = unshipped[0].removesuffix(FALLBACK_SUFFIX)
        raise UsageError(
            f"no shipped policy for {', '.join(unshipped)} (rl/policies/{first}/policy.pt is not in this version); "
            f"train it with `{train_command(first)}`, then evaluate --method "
            f"rl{FALLBACK_SUFFIX if unshipped[0].endswith(FALLBACK_SUFFIX) else ''} --checkpoint "
            f"runs/train/{first}/policy.pt"
        )
    uses_checkpoint = any(m.removesuffix(FALLBACK_SUFFIX) == "rl" for m in args.method)
    if uses_checkpoint and args.checkpoint is None:
        raise UsageError("--method rl needs --checkpoint PATH (a policy.pt or checkpoint.pt written by train)")
    if args.checkpoint is not None:
        if not uses_checkpoint:
            raise UsageError("--checkpoint is only for --method rl (the named learned methods use shipped weights)")
        if not args.checkpoint.is_file():
            raise UsageError(f"--checkpoint {str(args.checkpoint)!r} does not exist")
        from rl.ppo_lag import TrainFileError, load_train_file

        try:
            load_train_file(args.checkpoint)
        except TrainFileError as err:
            raise UsageError(f"--checkpoint: {err}") from None
        options["checkpoint"] = str(args.checkpoint.resolve())
    return args.method, scenarios, options


def _method_options(args) -> dict:
    """``--predictor``, ``--mpc-option`` and ``--fallback-option`` as the options every method factory
    receives (validated)."""
    import yaml

    from common.config import load_yaml

    from .predictors import make_mpc_config

    def key_values(flag: str, items: list[str]) -> dict:
        out = {}
        for item in items:
            key, sep, value = item.partition("=")
            if not sep or not key:
                raise UsageError(f"{flag} expects KEY=VALUE, got {item!r}")
            try:
                out[key] = load_yaml(value)
            except yaml.YAMLError:
                raise UsageError(f"{flag} {key}: cannot read value {value!r}") from None
        return out

    options = {"predictor": args.predictor, "mpc": key_values("--mpc-option", args.mpc_option)}
    fallback = key_values("--fallback-option", args.fallback_option)
    if fallback:
        # only when given, so that runs made before the option existed resume with the same description
        if not any(m.endswith(FALLBACK_SUFFIX) for m in args.method):
            raise UsageError(f"--fallback-option is for NAME{FALLBACK_SUFFIX} methods; none among --method")
        from planners.fallback import check_fallback_settings

        try:
            check_fallback_settings(fallback)
        except ValueError as err:
            raise UsageError(f"--fallback-option: {err}") from None
        options["fallback"] = fallback
    if args.policy_predictor is not None:
        # only when given, as --fallback-option: earlier runs resume with the same description
        if not any(is_learned(m) for m in args.method):
            raise UsageError("--policy-predictor is for learned methods (ours-cv, rl, ...); none among --method")
        options["policy_predictor"] = args.policy_predictor
    if args.batch_policies:
        # only when given, as --fallback-option: earlier runs resume with the same description
        if not any(is_learned(m) for m in args.method):
            raise UsageError("--batch-policies is for learned methods (ours-cv, rl, ...); none among --method")
        options["batch_policies"] = True
    if args.dtaci_preset != "default":
        options["dtaci"] = args.dtaci_preset
    try:
        make_mpc_config(options)
    except ValueError as err:
        raise UsageError(f"--mpc-option: {err}") from None
    for flag, predictor in (("--predictor", args.predictor), ("--policy-predictor", args.policy_predictor)):
        if predictor == "gst":
            try:
                from common import require

                from .predictors import make_predictor

                require("rl", f"{flag} gst")
                make_predictor("gst")
            except (ImportError, FileNotFoundError) as err:
                raise UsageError(f"{flag} gst is unavailable: {err}") from None
    return options


def _run_description(
    methods: list[str], scenarios: list[Scenario], args, options: dict, cross: list[tuple[str, Scenario]]
) -> dict:
    """The part of run.json that fixes the results; a resumed run must match it (methods and cross cells
    may only be added)."""
    return {
        "methods": methods,
        "method_options": options,
        "scenarios": [s.to_dict() for s in scenarios],
        "seeds": list(args.seeds),
        "episodes": args.episodes,
        "cross_cells": [[m, s.to_dict()] for m, s in cross],
    }


_GROWABLE = ("methods", "cross_cells")
"""Run-description entries a resume may extend: the episodes already run stay valid."""


_lock: RunLock | None = None


def _prepare_out(out: Path, description: dict, resume: bool, rerun_scenarios: list[str] = ()) -> list[dict]:
    """Check the output directory, lock it and return the records already there (resume). The configs of
    ``rerun_scenarios`` may differ from the run's (their episodes are dropped and run again)."""
    global _lock
    run_file, episodes_file = out / RUN_FILE, out / EPISODES_FILE
    if out.is_dir():
        _lock = RunLock(out)
        if not _lock.acquire():
            raise UsageError(f"another evaluate is writing to {str(out)!r}; wait for it or choose another --out")
    if not resume:
        if episodes_file.exists() or run_file.exists():
            raise UsageError(f"{str(out)!r} already holds a run; pass --resume to continue it or choose another --out")
        _check_writable(out)
        return []
    if not run_file.exists():
        raise UsageError(f"nothing to resume: {str(run_file)!r} does not exist")
    try:
        previous = json.loads(run_file.read_text())
    except json.JSONDecodeError:
        raise UsageError(f"{str(run_file)!r} is not valid JSON; cannot resume") from None
    previous_description = _without_prose(_with_scenario_settings_added({k: previous.get(k) for k in description}))
    wanted = _without_prose(description)
    if rerun_scenarios:
        for entry in (previous_description, wanted):
            entry["scenarios"] = [
                s if s["name"] not in rerun_scenarios else s["name"] for s in entry["scenarios"] or []
            ]
            entry["cross_cells"] = [
                [m, s if s["name"] not in rerun_scenarios else s["name"]] for m, s in entry["cross_cells"] or []
            ]
    changed = [k for k in description if wanted[k] != previous_description[k]]
    changed = [k for k in changed if not (k in _GROWABLE and _grows(previous_description[k], wanted[k]))]
    if changed:
        raise UsageError(
            f"--resume must repeat the original run (methods may only be added); these differ from "
            f"{str(run_file)!r}: " + ", ".join(changed)
        )
    _check_writable(out)
    try:
        return EpisodeLog.read(episodes_file)
    except ValueError as err:
        raise UsageError(str(err)) from None


def _scenario_entries(description: dict) -> list[dict]:
    """The scenario entries of a run description: the grid's, then the cross cells'."""
    return [*(description.get("scenarios") or []), *(s for _, s in description.get("cross_cells") or [])]


def _without_prose(description: dict) -> dict:
    """A run description as a resume compares it: without its scenarios' descriptions, which are prose (a
    corrected figure or typo in a scenario file changes no episode); everything else must match."""
    entry = json.loads(json.dumps(description))  # a copy, tuples as lists, as run.json holds them
    for scenario in _scenario_entries(entry):
        scenario.pop("description", None)
    return entry


def _record_descriptions(out: Path, description: dict) -> None:
    """A resumed run's scenarios described as their files describe them now."""
    now = {s["name"]: s["description"] for s in _scenario_entries(description)}

    def change(meta: dict) -> None:
        for scenario in _scenario_entries(meta):
            if scenario["name"] in now:
                scenario["description"] = now[scenario["name"]]

    _update_run_file(out, change)


def _update_run_file(out: Path, change) -> None:
    """Read run.json, let ``change`` edit it in place, write it back atomically."""
    meta = json.loads((out / RUN_FILE).read_text())
    change(meta)
    write_atomic(out / RUN_FILE, json.dumps(meta, indent=2) + "\n")


def _canonical(entry) -> str:
    """A run-description entry as comparable text (dicts in key order)."""
    return json.dumps(entry, sort_keys=True)


def _with_scenario_settings_added(description: dict) -> dict:
    """A recorded run description whose scenarios lack config fields added since get the value they ran
    with (:func:`sim.scenario.with_settings_added`)."""
    out = dict(description)
    if out.get("scenarios"):
        out["scenarios"] = [with_settings_added(s) for s in out["scenarios"]]
    if out.get("cross_cells"):
        out["cross_cells"] = [[m, with_settings_added(s)] for m, s in out["cross_cells"]]
    return out


def _grows(previous: list | None, wanted: list) -> bool:
    """Whether ``wanted`` keeps every entry of ``previous`` (None: an older run.json without the entry)."""
    return {_canonical(item) for item in previous or []} <= {_canonical(item) for item in wanted}


def _record_added_methods(out: Path, description: dict) -> None:
    """A resume that adds methods (or cross cells) extends run.json: its lists, and when (at which commit)
    they came; a cross cell is named ``method on scenario``."""
    methods, cells = description["methods"], description["cross_cells"]

    def add(meta: dict) -> None:
        added = [m for m in methods if m not in meta["methods"]]
        known = {_canonical(cell) for cell in meta.get("cross_cells") or []}
        added += [f"{m} on {scenario['name']}" for m, scenario in cells if _canonical([m, scenario]) not in known]
        if added:
            meta["methods"] = methods
            meta["cross_cells"] = cells
            meta.setdefault("methods_added", []).append(
                {"methods": added, "at": datetime.now(UTC).isoformat(timespec="seconds"), **_provenance()}
            )

    _update_run_file(out, add)


def main(argv: list[str] | None = None) -> int:
    global _lock
    try:
        return _main(argv)
    except UsageError as err:
        print(f"evaluate: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    finally:
        if _lock is not None:
            _lock.release()
            _lock = None


def _main(argv: list[str] | None) -> int:
    from rich.console import Console

    args = build_parser().parse_args(argv)
    console = Console()
    if "COLUMNS" in os.environ:
        console = Console(width=max(40, int(os.environ["COLUMNS"])) if os.environ["COLUMNS"].isdigit() else None)
    elif not console.is_terminal:
        console = Console(width=150)  # logs and pipes: keep each table row on one line
    if args.list:
        _print_list(console)
        return 0
    started = time.perf_counter()
    missing = _apply_suite(args)
    methods, scenarios, options = _validate(args)
    cross = [(m, get_scenario(name)) for m, name in args.cross]
    out = args.out or Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S")
    description = _run_description(methods, scenarios, args, options, cross)
    if args.suite is not None and args.resume:
        _restore_suite_run(args, out, console)
    rerun_scenarios = [get_scenario(name).name for name in args.rerun_scenario or []]
    existing = _prepare_out(out, description, args.resume, rerun_scenarios)
    if not args.resume:
        meta = {
            **description,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            **_provenance(),
            "resolved_configs": _resolved_configs(methods, options),
            "argv": sys.argv[1:] if argv is None else list(argv),
        }
        write_atomic(out / RUN_FILE, json.dumps(meta, indent=2) + "\n")
    else:
        rerun = args.rerun or []
        kept = [r for r in existing if r["method"] not in rerun and r["scenario"] not in rerun_scenarios]
        _check_resolved_configs(out, _resolved_configs(methods, options), kept, options)  # before any drop
        if rerun or rerun_scenarios:
            _drop_records(out, kept, rerun, rerun_scenarios, description, dropped=len(existing) - len(kept))
            existing = kept
        _record_added_methods(out, description)
        _record_descriptions(out, description)

    grid = [(m, s) for m in methods for s in scenarios]
    cells = list({(m, s.name): (m, s) for m, s in grid + cross}.values())  # a cross cell may repeat one of the grid
    wanted = {(m, s.name, seed, e) for m, s in cells for seed in args.seeds for e in range(args.episodes)}
    done = {episode_key(r) for r in existing} & wanted
    jobs = []
    for m, s in cells:
        tasks = tuple(
            (seed, e) for seed in args.seeds for e in range(args.episodes) if (m, s.name, seed, e) not in done
        )
        if tasks:
            jobs.append(Job(m, s, tasks, options))
    outputs = Outputs(
        trajectory_dir=_subdir(out, "trajectories") if args.save_trajectories else None,
        render_dir=_subdir(out, "renders") if args.render else None,
        render_episodes=args.render,
        render_stride=args.render_stride,
        render_colors=args.render_colors,
        render_fps=args.render_fps,
    )
    records = [r for r in existing if episode_key(r) in wanted]
    log = EpisodeLog(out / EPISODES_FILE)
    kept = len(records)
    status = _execute(jobs, outputs, args, log, records, total=len(wanted), console=console)
    if status != 0:  # an interrupted or failed run's time counts too: the page's total is the run's
        _record_invocation(out, time.perf_counter() - started, episodes_run=len(records) - kept, stopped=status)
        return status
    summary = summarize(records)
    write_atomic(out / SUMMARY_JSON, summary_json(summary))
    write_atomic(out / TIMING_JSON, json.dumps(timing(records), indent=2, sort_keys=True) + "\n")
    shown = list(dict.fromkeys([s.name for s in scenarios] + [s.name for _, s in cross]))
    write_atomic(out / SUMMARY_CSV, summary_csv(summary, shown, methods))
    write_atomic(out / SUMMARY_MD, summary_markdown(summary, shown, methods))
    for table in tables(summary, shown, methods, width=console.width):
        console.print(table)
    console.print(f"results: {out / SUMMARY_JSON}, {out / SUMMARY_CSV}, {out / SUMMARY_MD}, {out / EPISODES_FILE}")
    _record_invocation(out, time.perf_counter() - started, episodes_run=sum(len(job.tasks) for job in jobs))
    if args.suite is not None:
        _write_suite_report(args, out, summary, records, scenarios, methods, missing)
        console.print(f"results page: {args.report}")
    failing = {key: rate for key, rate in failure_rates(summary).items() if rate > args.max_failure_rate}
    for (method, scenario), rate in sorted(failing.items()):
        print(
            f"evaluate: warning: {method} in {scenario}: the MPC failed to solve on {100 * rate:.2f} % of its "
            f"steps (threshold {100 * args.max_failure_rate:.2f} %, --max-failure-rate); its results are not "
            "those of a working MPC",
            file=sys.stderr,
        )
    return EXIT_SOLVER_FAILURES if failing else 0


def _record_invocation(out: Path, wall_s: float, episodes_run: int, stopped: int | None = None) -> None:
    """Each evaluate adds its wall time to run.json, so a resumed run's total is known; one that stopped
    early (interrupted, a worker failed) also records its exit status."""
    invocation = {
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "wall_s": round(wall_s, 1),
        "episodes_run": episodes_run,
        **({"exit_status": stopped} if stopped is not None else {}),
    }
    _update_run_file(out, lambda meta: meta.setdefault("invocations", []).append(invocation))


def _restore_suite_run(args, out: Path, console) -> None:
    """A suite resumed where no run is (a fresh clone) starts from the run kept beside its page."""
    archive = archive_dir(args.report, SUITES[args.suite])
    if (out / RUN_FILE).exists() or not (archive / RUN_FILE).is_file():
        return
    try:
        count = restore_run(archive, out)
    except FileExistsError as err:
        raise UsageError(str(err)) from None
    console.print(f"restored {count:,} episodes of the run behind {args.report} from {archive} into {out}")


def _write_suite_report(args, out: Path, summary, records, scenarios, methods, missing) -> None:
    """The suite's extra measurements (coverage, loop timing, Ray scaling) and its results page."""
    from .report import plot_scaling, shipped_policies, write_report
    from .suite import archive_run, coverage_table, loop_timing

    suite = SUITES[args.suite]
    archive = archive_dir(args.report, suite)
    img = args.report.parent / "img"
    img.mkdir(parents=True, exist_ok=True)
    coverage = coverage_table(scenarios, min(suite.coverage_episodes, args.episodes), args.seeds[0], out)
    timing = loop_timing(img)
    scaling = None
    if args.backend == "ray" and args.address is None:
        from .ray_backend import measure_scaling

        scaling = measure_scaling(list(range(1, (os.cpu_count() or 1) + 1)))
        write_atomic(out / "ray_scaling.json", json.dumps(scaling, indent=2) + "\n")
        plot_scaling(scaling, img / "ray_scaling.png")
    meta = json.loads((out / RUN_FILE).read_text())
    argv = meta.get("argv") or []
    run = {
        "command": "evaluate " + " ".join(argv),
        "wall_s": sum(i["wall_s"] for i in meta["invocations"]),
        "invocations": len(meta["invocations"]),
        "estimated_invocations": sum(bool(i.get("estimated")) for i in meta["invocations"]),
        "methods_added": [
            (a["methods"], a.get("git_commit"), a.get("git_dirty")) for a in meta.get("methods_added", [])
        ],
        "reruns": [
            (r.get("methods", []), r.get("scenarios", []), r.get("git_commit"), r.get("git_dirty"))
            for r in meta.get("reruns", [])
        ],
        "backend": args.backend,
        "workers": args.workers,
        "machine": f"{meta.get('machine')} ({os.cpu_count()} CPUs)",
        "git_commit": meta.get("git_commit"),
        "git_dirty": meta.get("git_dirty"),
        "created": meta.get("created"),
        "episodes_total": len(records),
        "resumed": args.resume,
        "protocol": f"{len(args.seeds)} seed{'s' if len(args.seeds) > 1 else ''} x {args.episodes} episodes",
        "archive": os.path.relpath(archive, args.report.parent),
    }
    archive_run(out, records, archive)
    policies = shipped_policies(methods, img) if any(m not in SUITES[args.suite].methods for m in methods) else {}
    write_report(
        args.report,
        summary=summary,
        records=records,
        scenarios=[s.name for s in scenarios],
        methods=methods,
        missing=missing,
        coverage=coverage,
        timing=timing,
        scaling=scaling,
        policies=policies,
        run=run,
        cross=(suite.cross_methods, (suite.scenarios[0], *suite.cross_scenarios)) if suite.cross_methods else None,
    )


def _print_list(console) -> None:
    """Methods and scenarios, one per entry, wrapped with a hanging indent under the description."""
    import textwrap

    width = max(60, min(console.width, 120))
    rows = [("method", name, METHODS[name].description) for name in sorted(METHODS)]
    rows.append(("method", "NAME+fallback", "any method above under the conformal-MPC safety fallback"))
    rows += [("scenario", name, get_scenario(name).description) for name in builtin_scenarios()]
    name_width = max(len(name) for _, name, _ in rows) + 2
    indent = " " * (9 + name_width)
    for kind, name, text in rows:
        lines = textwrap.wrap(
            text, width=width, initial_indent=f"{kind:<9}{name:<{name_width}}", subsequent_indent=indent
        )
        console.print("\n".join(lines), markup=False, highlight=False, soft_wrap=True)


def _subdir(out: Path, name: str) -> Path:
    path = out / name
    path.mkdir(exist_ok=True)
    return path


def _execute(jobs, outputs, args, log: EpisodeLog, records: list[dict], total: int, console) -> int:
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (
        TextColumn("evaluating"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=console, disable=args.quiet, transient=False) as progress:
        bar = progress.add_task("episodes", total=total, completed=len(records))

        def on_record(record: dict) -> None:
            log.append([record])
            records.append(record)
            progress.advance(bar)

        with stop_requests() as stop_requested:  # finish the current step, then stop cleanly
            try:
                dispatch, extra = run_jobs, {}
                if args.backend == "ray":
                    from .ray_backend import run_jobs_ray

                    dispatch, extra = run_jobs_ray, {"address": args.address}
                dispatch(
                    jobs,
                    outputs,
                    workers=args.workers,
                    batch_size=args.batch_size,
                    on_record=on_record,
                    stop=stop_requested,
                    **extra,
                )
            except KeyboardInterrupt:
                console.print(
                    f"interrupted: {len(records)} of {total} episodes kept in {log.path}; "
                    "rerun the same command with --resume to continue"
                )
                return 130
            except WorkerError as err:
                print(
                    f"evaluate: a worker failed ({len(records)} episodes kept in {log.path}):\n{err}", file=sys.stderr
                )
                return 1
            finally:  # the log is synced and closed on every way out
                log.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

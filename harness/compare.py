"""``compare-episodes A B``: do two methods differ on the same episodes, beyond chance?

Two ``evaluate`` runs with the same scenarios, seeds and episode numbers start every episode from the same
state, so their episodes pair up one to one. This reads the episode records of both, pairs them by
(scenario, seed, episode), and counts, per scenario, the episodes where both collided, only A did, and
only B did. Only the pairs where one collided and the other did not say anything about which is safer;
if the two were equally safe, each such pair would go either way with probability 1/2, and the p-value is
that of the exact two-sided binomial test on them (an exact McNemar test). ``--outcome success`` or
``timeout`` pairs that outcome instead.

    compare-episodes runs/eval/ours-cv runs/eval/ours-cv-seed1
    compare-episodes docs/data/suite-paper:ours-cv+fallback docs/data/suite-paper:ours-cv

A side is a run directory (its ``episodes.jsonl``, or the ``episodes.jsonl.xz`` of a suite archive), or an
episodes file (``.jsonl`` or ``.jsonl.xz``), with ``:METHOD`` to pick one method from a file that holds
several. Where both sides have a ``run.json`` whose scenario configurations differ, that scenario's episodes
are not the same starts: it is refused, and named. Episodes only one side has are left out and counted.
Prints a table (rates over the paired episodes) and, with ``--json``, writes the counts and p-values.
"""

from __future__ import annotations

import argparse
import functools
import json
import lzma
import sys
from dataclasses import dataclass
from pathlib import Path

from common.cli import plain

from .records import EPISODES_FILE, RUN_FILE, json_safe, parse_records, write_atomic
from .suite import ARCHIVED_EPISODES

OUTCOMES = ("collision", "success", "timeout")


@dataclass
class Side:
    """One side of the comparison: the episodes of one method, keyed by (scenario, seed, episode)."""

    label: str
    method: str
    episodes: dict[tuple[str, int, int], dict]
    scenario_configs: dict[str, dict] | None  # name -> config, from the run's run.json (None: no run.json)


def episodes_path(path: Path) -> Path:
    """The episodes file of a run directory or suite archive, or ``path`` itself when it is a file."""
    if path.is_dir():
        for name in (EPISODES_FILE, ARCHIVED_EPISODES):
            if (path / name).is_file():
                return path / name
        raise ValueError(f"{path}: no {EPISODES_FILE} or {ARCHIVED_EPISODES} in this directory")
    if path.is_file():
        return path
    raise ValueError(f"{path}: no such file or directory")


def read_records(path: Path) -> list[dict]:
    """Every record of an episodes file (``.xz``-compressed or not), read as :class:`EpisodeLog` reads a run's.
    Both sides of a comparison often read one file (two methods of the suite archive): it is parsed once."""
    stat = path.stat()
    return _read_records(path.resolve(), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=2)
def _read_records(path: Path, mtime_ns: int, size: int) -> list[dict]:
    try:
        data = lzma.decompress(path.read_bytes()) if path.suffix == ".xz" else path.read_bytes()
    except (OSError, lzma.LZMAError) as err:
        raise ValueError(f"{path}: cannot be read as an episodes file ({err})") from None
    return parse_records(data, path)  # read only: a run's partial last line is skipped, not cut off


def scenario_configs(run_file: Path) -> dict[str, dict] | None:
    if not run_file.is_file():
        return None
    try:
        scenarios = json.loads(run_file.read_text()).get("scenarios") or []
        return {s["name"]: s.get("config") for s in scenarios}
    except (json.JSONDecodeError, AttributeError, KeyError, TypeError):
        return None  # an unreadable run.json cannot vouch for either answer; the pairing goes on unchecked


def load_side(spec: str) -> Side:
    """``PATH`` or ``PATH:METHOD`` as a :class:`Side`."""
    path, method = Path(spec), None
    if not path.exists() and ":" in spec:
        head, _, method = spec.rpartition(":")
        path = Path(head)
    file = episodes_path(path)
    records = read_records(file)
    methods = sorted({r["method"] for r in records})
    if not records:
        raise ValueError(f"{file}: holds no episodes")
    if method is None:
        if len(methods) > 1:
            raise ValueError(
                f"{file} holds {len(methods)} methods; name one as {spec}:METHOD, from: {', '.join(methods)}"
            )
        method = methods[0]
    elif method not in methods:
        raise ValueError(f"{file}: no episodes of method {method!r}; it holds: {', '.join(methods)}")
    episodes = {(r["scenario"], int(r["seed"]), int(r["episode"])): r for r in records if r["method"] == method}
    return Side(spec, method, episodes, scenario_configs(file.parent / RUN_FILE))


def binomial_p(k: int, n: int) -> float:
    """Exact two-sided binomial p-value of ``k`` of ``n`` pairs going one way when each goes either way with
    probability 1/2 (1.0 when there are none)."""
    if n == 0:
        return 1.0
    from scipy.stats import binomtest

    return float(binomtest(k, n, 0.5).pvalue)


def compare(a: Side, b: Side, outcome: str = "collision", scenarios: list[str] | None = None) -> dict:
    """Paired counts per scenario (and pooled over the scenarios, as ``all``), with rates over the pairs."""
    if outcome not in OUTCOMES:
        raise ValueError(f"outcome must be one of {', '.join(OUTCOMES)}, got {outcome!r}")
    held = {k[0] for k in a.episodes} | {k[0] for k in b.episodes}
    listed = [s for side in (a, b) for s in (side.scenario_configs or {}) if s in held]  # run.json's order
    present = list(dict.fromkeys(listed + sorted(held)))
    if scenarios:
        unknown = [s for s in scenarios if s not in present]
        if unknown:
            raise ValueError(f"scenario(s) {', '.join(unknown)} in neither side; they hold: {', '.join(sorted(held))}")
    chosen = scenarios or present
    differing = [
        s
        for s in chosen
        if a.scenario_configs is not None
        and b.scenario_configs is not None
        and s in a.scenario_configs
        and s in b.scenario_configs
        and a.scenario_configs[s] != b.scenario_configs[s]
    ]
    rows, pooled = [], []
    for scenario in chosen:
        if scenario in differing:
            continue
        keys_a = {k for k in a.episodes if k[0] == scenario}
        keys_b = {k for k in b.episodes if k[0] == scenario}
        paired = sorted(keys_a & keys_b)
        if not paired:
            continue
        row = _counts(a, b, paired, outcome)
        row.update(scenario=scenario, only_in_a=len(keys_a - keys_b), only_in_b=len(keys_b - keys_a))
        rows.append(row)
        pooled += paired
    if len(rows) > 1:
        row = _counts(a, b, pooled, outcome)
        row.update(
            scenario="all", only_in_a=sum(r["only_in_a"] for r in rows), only_in_b=sum(r["only_in_b"] for r in rows)
        )
        rows.append(row)
    return {
        "a": {"source": a.label, "method": a.method},
        "b": {"source": b.label, "method": b.method},
        "outcome": outcome,
        "scenarios": rows,
        "refused_scenarios": differing,
    }


def _counts(a: Side, b: Side, keys: list[tuple], outcome: str) -> dict:
    hit_a = [a.episodes[k]["outcome"] == outcome for k in keys]
    hit_b = [b.episodes[k]["outcome"] == outcome for k in keys]
    both = sum(x and y for x, y in zip(hit_a, hit_b))
    only_a = sum(x and not y for x, y in zip(hit_a, hit_b))
    only_b = sum(y and not x for x, y in zip(hit_a, hit_b))
    n = len(keys)

    def rates(side: Side) -> dict:
        outcomes = [side.episodes[k]["outcome"] for k in keys]
        return {name: 100.0 * outcomes.count(name) / n for name in OUTCOMES}

    return {
        "paired": n,
        "rates_a": rates(a),
        "rates_b": rates(b),
        "both": both,
        "only_a": only_a,
        "only_b": only_b,
        "p": binomial_p(only_a, only_a + only_b),
    }


def format_p(p: float) -> str:
    return "<0.001" if p < 0.001 else f"{p:.3f}"


def table(result: dict):
    """The paired counts as a rich Table that fits 80 columns (timeout rates are in the JSON)."""
    from rich import box
    from rich.table import Table

    a, b = result["a"], result["b"]
    table = Table(
        title=f"A = {a['method']} ({a['source']})\nB = {b['method']} ({b['source']})\n"
        f"paired outcome: {result['outcome']}",
        title_justify="left",
        box=box.SIMPLE_HEAD,
        pad_edge=False,
    )
    for header in ("scenario", "pairs", "A SR/CR", "B SR/CR", "both", "only A", "only B", "p"):
        table.add_column(header, justify="left" if header == "scenario" else "right", no_wrap=True)
    for r in result["scenarios"]:
        rates = [f"{r[side]['success']:.2f}/{r[side]['collision']:.2f}" for side in ("rates_a", "rates_b")]
        table.add_row(
            r["scenario"],
            str(r["paired"]),
            *rates,
            str(r["both"]),
            str(r["only_a"]),
            str(r["only_b"]),
            format_p(r["p"]),
        )
    return table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="compare-episodes",
        description=plain(__doc__.split("\n\n")[0]),
        epilog=plain("\n\n".join(__doc__.split("\n\n")[1:])),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("a", help="run directory, suite archive or episodes file, optionally :METHOD")
    parser.add_argument("b", help="the same, for the other side")
    parser.add_argument("--outcome", choices=OUTCOMES, default="collision", help="the outcome to pair (collision)")
    parser.add_argument("--scenario", nargs="+", help="only these scenarios (default: every one either side holds)")
    parser.add_argument("--json", type=Path, help="also write the counts and p-values to this file")
    args = parser.parse_args(argv)
    try:
        result = compare(load_side(args.a), load_side(args.b), args.outcome, args.scenario)
    except ValueError as err:
        print(f"compare-episodes: error: {err}", file=sys.stderr)
        return 2
    from rich.console import Console

    console = Console()
    for scenario in result["refused_scenarios"]:
        console.print(f"{scenario}: refused, the two runs' scenario configurations differ (not the same episodes)")
    if not result["scenarios"]:
        print("compare-episodes: error: the two sides have no episode in common", file=sys.stderr)
        return 2
    console.print(table(result))
    unmatched = [r for r in result["scenarios"] if r["scenario"] != "all" and (r["only_in_a"] or r["only_in_b"])]
    for r in unmatched:
        console.print(f"{r['scenario']}: left out {r['only_in_a']} episodes only A has and {r['only_in_b']} only B has")
    if args.json:
        write_atomic(args.json, json.dumps(json_safe(result), indent=1) + "\n")
    return 0

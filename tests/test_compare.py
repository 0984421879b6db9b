"""`compare-episodes`: paired outcome counts and exact p-values, checked against hand-worked episodes."""

from __future__ import annotations

import json
import lzma

import pytest

from harness.compare import compare, load_side, main


def record(method: str, scenario: str, seed: int, episode: int, outcome: str) -> dict:
    return {"method": method, "scenario": scenario, "seed": seed, "episode": episode, "outcome": outcome, "time": 10.0}


def write_run(directory, records, configs=None):
    """An evaluate-like run directory: episodes.jsonl and, when ``configs`` is given, run.json."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    if configs is not None:
        scenarios = [{"name": name, "description": "", "config": config} for name, config in configs.items()]
        (directory / "run.json").write_text(json.dumps({"scenarios": scenarios}))
    return directory


# Scenario "default", seed 0, episodes 0..9. A and B collide together in 0; only B in 1..5; only A in 6;
# B times out in 7 where A succeeds; 8, 9 both succeed. Episode 10 is A's alone, 11 B's alone.
A_OUTCOMES = [
    "collision",
    "success",
    "success",
    "success",
    "success",
    "success",
    "collision",
    "success",
    "success",
    "success",
]
B_OUTCOMES = [
    "collision",
    "collision",
    "collision",
    "collision",
    "collision",
    "collision",
    "success",
    "timeout",
    "success",
    "success",
]


@pytest.fixture
def two_runs(tmp_path):
    a = [record("planner-a", "default", 0, i, o) for i, o in enumerate(A_OUTCOMES)] + [
        record("planner-a", "default", 0, 10, "collision")
    ]
    b = [record("planner-b", "default", 0, i, o) for i, o in enumerate(B_OUTCOMES)] + [
        record("planner-b", "default", 0, 11, "collision")
    ]
    # groups: 4 paired episodes over two seeds, A collides in all, B in none
    a += [record("planner-a", "groups", s, i, "collision") for s in (0, 1) for i in (0, 1)]
    b += [record("planner-b", "groups", s, i, "success") for s in (0, 1) for i in (0, 1)]
    return write_run(tmp_path / "a", a), write_run(tmp_path / "b", b)


def test_counts_and_exact_p_values_match_the_hand_worked_episodes(two_runs):
    result = compare(load_side(str(two_runs[0])), load_side(str(two_runs[1])))
    rows = {r["scenario"]: r for r in result["scenarios"]}
    default = rows["default"]
    assert (default["paired"], default["both"], default["only_a"], default["only_b"]) == (10, 1, 1, 5)
    # two-sided exact binomial: P(X <= 1) + P(X >= 5) for X ~ Bin(6, 1/2) = (1 + 6 + 6 + 1) / 64
    assert default["p"] == pytest.approx(14 / 64)
    assert default["rates_a"] == pytest.approx({"collision": 20.0, "success": 80.0, "timeout": 0.0})
    assert default["rates_b"] == pytest.approx({"collision": 60.0, "success": 30.0, "timeout": 10.0})
    assert (default["only_in_a"], default["only_in_b"]) == (1, 1)  # episodes 10 and 11 pair with nothing
    groups = rows["groups"]
    assert (groups["paired"], groups["both"], groups["only_a"], groups["only_b"]) == (4, 0, 4, 0)
    assert groups["p"] == pytest.approx(2 / 16)
    pooled = rows["all"]
    assert (pooled["paired"], pooled["both"], pooled["only_a"], pooled["only_b"]) == (14, 1, 5, 5)
    assert pooled["p"] == pytest.approx(1.0)


def test_another_outcome_can_be_paired(two_runs):
    result = compare(load_side(str(two_runs[0])), load_side(str(two_runs[1])), outcome="success", scenarios=["default"])
    (row,) = result["scenarios"]  # one scenario chosen: no pooled row
    assert (row["both"], row["only_a"], row["only_b"]) == (2, 6, 1)
    assert row["p"] == pytest.approx(16 / 128)  # P(X <= 1) + P(X >= 6), X ~ Bin(7, 1/2)


def test_a_method_is_picked_from_a_compressed_file_of_several(tmp_path, two_runs):
    lines = (two_runs[0] / "episodes.jsonl").read_text() + (two_runs[1] / "episodes.jsonl").read_text()
    archive = tmp_path / "suite"
    archive.mkdir()
    with lzma.open(archive / "episodes.jsonl.xz", "wt") as f:
        f.write(lines + '{"method": "planner-a", "scen')  # a partial last line, as a killed run leaves
    with pytest.raises(ValueError, match=r"holds 2 methods; name one .*planner-a, planner-b"):
        load_side(str(archive))
    with pytest.raises(ValueError, match="no episodes of method 'planner-c'"):
        load_side(f"{archive}:planner-c")
    result = compare(load_side(f"{archive}:planner-a"), load_side(f"{archive}/episodes.jsonl.xz:planner-b"))
    assert {r["scenario"]: r["only_b"] for r in result["scenarios"]} == {"default": 5, "groups": 0, "all": 5}


def test_a_scenario_whose_configurations_differ_is_refused(tmp_path):
    a = [record("x", s, 0, 0, "collision") for s in ("default", "groups")]
    b = [record("y", s, 0, 0, "success") for s in ("default", "groups")]
    run_a = write_run(tmp_path / "a", a, {"default": {"humans": 20}, "groups": {"group_size": 3}})
    run_b = write_run(tmp_path / "b", b, {"default": {"humans": 20}, "groups": {"group_size": 4}})
    result = compare(load_side(str(run_a)), load_side(str(run_b)))
    assert result["refused_scenarios"] == ["groups"]
    assert [r["scenario"] for r in result["scenarios"]] == ["default"]


def test_scenarios_come_in_the_order_of_the_runs_run_json(tmp_path):
    scenarios = ("default", "rushing", "sf", "groups")
    a = [record("x", s, 0, 0, "collision") for s in scenarios]
    b = [record("y", s, 0, 0, "success") for s in scenarios]
    run_a = write_run(tmp_path / "a", a, {s: {} for s in scenarios})
    run_b = write_run(tmp_path / "b", b)  # no run.json: the other side's order holds
    result = compare(load_side(str(run_a)), load_side(str(run_b)))
    assert [r["scenario"] for r in result["scenarios"]] == [*scenarios, "all"]


def test_the_command_prints_the_table_and_writes_json(two_runs, tmp_path, capsys):
    out = tmp_path / "cmp.json"
    assert main([str(two_runs[0]), str(two_runs[1]), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "A = planner-a" in printed and "0.219" in printed
    assert "default: left out 1 episodes only A has and 1 only B has" in printed
    assert json.loads(out.read_text())["scenarios"][0]["only_b"] == 5


@pytest.mark.parametrize(
    "argv, message",
    [
        (["{a}", "{tmp}/missing"], "missing: no such file or directory"),
        (["{a}", "{tmp}"], "no episodes.jsonl or episodes.jsonl.xz in this directory"),
        (["{a}", "{a}", "--scenario", "sf"], "scenario(s) sf in neither side"),
        (["{a}", "{tmp}/bad.jsonl"], "bad.jsonl: line 1 is not an episode record of evaluate"),
    ],
)
def test_bad_input_gets_a_clear_error(two_runs, tmp_path, capsys, argv, message):
    (tmp_path / "bad.jsonl").write_text('{"method": "x"}\n{"method": "x"}\n')
    args = [s.format(a=two_runs[0], tmp=tmp_path) for s in argv]
    assert main(args) == 2
    assert message in capsys.readouterr().err


def test_an_episode_written_twice_counts_as_first_written_as_in_evaluate(tmp_path):
    first = record("x", "default", 0, 0, "collision")
    rewritten = record("x", "default", 0, 0, "success")  # the same episode, written again (two writers)
    run_a = write_run(tmp_path / "a", [first, rewritten])
    run_b = write_run(tmp_path / "b", [record("y", "default", 0, 0, "success")])
    (row,) = compare(load_side(str(run_a)), load_side(str(run_b)))["scenarios"]
    assert (row["paired"], row["only_a"]) == (1, 1)

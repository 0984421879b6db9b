"""The ``evaluate`` CLI: files, determinism across workers, bad input, interruption and resume."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from harness.cli import main
from harness.records import EpisodeLog

BASE = [
    "--method",
    "orca",
    "sf",
    "--scenario",
    "default",
    "rushing",
    "--episodes",
    "6",
    "--seeds",
    "0",
    "1",
    "--quiet",
    "--batch-size",
    "4",
]


def run_cli(args, capsys=None):
    code = main([str(a) for a in args])
    captured = capsys.readouterr() if capsys else None
    return code, captured


def test_run_writes_every_file(tmp_path, capsys):
    out = tmp_path / "run"
    code, captured = run_cli(BASE + ["--out", out, "--save-trajectories"], capsys)
    assert code == 0, captured.err
    assert "scenario: default" in captured.out and "SR %" in captured.out
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"orca", "sf"} and set(summary["orca"]) == {"default", "rushing"}
    entry = summary["orca"]["default"]
    for key in ("sr", "cr", "tr", "nt", "pl", "itr", "sd"):
        assert key in entry and key in entry["std"]
    assert entry["episodes"] == 12 and set(entry["per_seed"]) == {"0", "1"}
    assert entry["sr"] + entry["cr"] + entry["tr"] == pytest.approx(1.0)
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 2 * 2 * 2 * 6
    record = json.loads(lines[0])
    for key in ("method", "scenario", "seed", "episode", "outcome", "steps", "time", "path_length", "danger_steps"):
        assert key in record
    csv_rows = (out / "summary.csv").read_text().splitlines()
    assert csv_rows[0].startswith("scenario,method,episodes,sr [0-1],cr [0-1]") and len(csv_rows) == 5
    md_rows = (out / "summary.md").read_text().splitlines()
    assert md_rows[0].startswith("| scenario | method | episodes | SR %") and len(md_rows) == 2 + 4
    sr, std = entry["sr"] * 100, entry["std"]["sr"] * 100
    assert md_rows[2].startswith(f"| default | `orca` | 12 | {sr:.2f} ± {std:.2f} |")
    files = sorted((out / "trajectories").iterdir())
    assert len(files) == 48
    with np.load(files[0]) as data:
        assert data["human_pos"].shape[1:] == (20, 2) and data["robot_pos"].shape[1] == 2
        assert str(data["outcome"]) in ("success", "collision", "timeout")
    run_json = json.loads((out / "run.json").read_text())
    assert run_json["methods"] == ["orca", "sf"] and run_json["episodes"] == 6
    assert run_json["git_dirty"] in (True, False, None) and "numpy" in run_json["packages"]
    assert run_json["resolved_configs"]["mpc"]["horizon"] == 8 and run_json["resolved_configs"]["dtaci"]["alpha"] == 0.1
    md_order = [line.split("|")[1:3] for line in (out / "summary.md").read_text().splitlines()[2:]]
    csv_order = [row.split(",")[:2] for row in csv_rows[1:]]
    assert [[a.strip(), b.strip().strip("`")] for a, b in md_order] == csv_order  # the same rows, same order


def test_summary_is_identical_for_any_worker_count(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    assert main([str(a) for a in BASE + ["--out", one, "--workers", "1"]]) == 0
    assert main([str(a) for a in BASE + ["--out", two, "--workers", "2", "--batch-size", "3"]]) == 0
    assert (one / "summary.json").read_text() == (two / "summary.json").read_text()
    assert (one / "summary.csv").read_text() == (two / "summary.csv").read_text()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--method", "teleport"], "unknown method 'teleport'"),
        (["--method", "orca", "--scenario", "moon"], "unknown scenario 'moon'"),
        (["--method", "orca", "--episodes", "0"], "--episodes must be positive"),
        (["--method", "orca", "--episodes", "-3"], "--episodes must be positive"),
        (["--method", "orca", "--episodes", "many"], "invalid int value"),
        (["--method", "orca", "--workers", "0"], "--workers must be positive"),
        (["--method"], "expected at least one argument"),
        ([], "--method is required"),
        (["--method", "orca", "--frobnicate"], "unrecognized arguments"),
        (["--method", "orca", "--seeds", "-1"], "--seeds must be >= 0"),
        (["--method", "mpc", "--mpc-option", "horizon=1"], "horizon must be >= 2"),
        (["--method", "mpc", "--mpc-option", "horizon=0"], "horizon must be >= 2"),
        (["--method", "mpc", "--mpc-option", "foo=1"], "unknown key 'mpc.foo'"),
        (["--method", "mpc", "--mpc-option", "solver=clarabl"], "not an installed QP solver"),
        (["--method", "mpc", "--mpc-option", "time_limit=.inf"], "time_limit must be finite"),
        (["--method", "mpc", "--mpc-option", "time_limit=1e400"], "time_limit must be finite"),  # read as a number
        (["--method", "orca+fallback", "--fallback-option", "check_steps=0"], "check_steps must be an integer >= 1"),
        (["--method", "orca+fallback", "--fallback-option", "check_steps=1.5"], "got 1.5"),
        (["--method", "orca+fallback", "--fallback-option", "stuck_progress=-1"], "stuck_progress must be"),
        (["--method", "orca+fallback", "--fallback-option", "horizon=3"], "unknown fallback setting 'horizon'"),
        (["--method", "orca+fallback", "--fallback-option", "check_steps"], "expects KEY=VALUE"),
        (["--method", "orca", "--fallback-option", "check_steps=6"], "is for NAME+fallback methods"),
        (["--method", "orca+fallback", "mpc", "--policy-predictor", "gst"], "--policy-predictor is for learned"),
        (["--method", "ours-cv", "--policy-predictor", "lstm"], "invalid choice: 'lstm'"),
        (["--method", "orca", "mpc", "--batch-policies"], "--batch-policies is for learned methods"),
        (["--method", "orca", "--batch-size", "0"], "--batch-size must be positive"),
        (["--method", "orca", "--render", "-1"], "--render must be >= 0"),
        (["--method", "orca", "orca"], "lists a method twice"),
        (["--method", "orca", "--seeds", "1", "1"], "lists a seed twice"),
        (["--method", "rl"], "--method rl needs --checkpoint"),
        (["--method", "orca", "--checkpoint", "x.pt"], "--checkpoint is only for --method rl"),
        (["--method", "orca", "--max-failure-rate", "2"], "--max-failure-rate must lie in [0, 1]"),
        (["--method", "orca", "--rerun", "orca"], "--rerun is for --resume"),
        (["--method", "orca", "--resume", "--rerun", "sf"], "--rerun 'sf' is not among the run's methods (orca)"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    out = tmp_path / "never"
    code, captured = run_cli(args + ["--out", out], capsys)
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], captured.err
    assert not out.exists()


@pytest.mark.parametrize(
    "content, reason",
    [
        (b"version https://git-lfs.github.com/spec/v1\n", "UnpicklingError"),  # a Git LFS pointer
        (b"PK\x03\x04" + bytes(64), "is not a file written by train"),  # a truncated zip, as torch saves
        (None, "no state_dict or policy in it"),  # a torch file of another kind
    ],
)
def test_an_unreadable_checkpoint_is_one_line_and_exit_2(tmp_path, capsys, content, reason):
    torch = pytest.importorskip("torch")
    bad = tmp_path / "policy.pt"
    if content is None:
        torch.save({"weights": torch.zeros(2)}, bad)
    else:
        bad.write_bytes(content)
    out = tmp_path / "never"
    code, captured = run_cli(["--method", "rl", "--checkpoint", bad, "--episodes", "1", "--out", out], capsys)
    lines = captured.err.strip().splitlines()
    assert code == 2 and len(lines) == 1, captured.err
    assert f"--checkpoint: {str(bad)!r} is not a file written by train" in lines[0] and reason in lines[0]
    assert not out.exists()


def test_malformed_scenario_file(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("humans: {num: lots}\n")
    code, captured = run_cli(["--method", "orca", "--scenario", bad, "--out", tmp_path / "o"], capsys)
    assert code == 2 and "humans.num must be an integer" in captured.err
    assert len(captured.err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_unwritable_out_dir(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    code, captured = run_cli(["--method", "orca", "--episodes", "1", "--out", blocker / "sub"], capsys)
    assert code == 2 and "cannot write to output directory" in captured.err
    assert len(captured.err.strip().splitlines()) == 1


def test_existing_run_needs_resume_and_resume_must_match(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["--method", "orca", "--episodes", "2", "--quiet", "--out", out]
    assert run_cli(args, capsys)[0] == 0
    code, captured = run_cli(args, capsys)
    assert code == 2 and "--resume" in captured.err
    code, captured = run_cli(["--method", "sf", "--episodes", "2", "--quiet", "--out", out, "--resume"], capsys)
    assert code == 2 and "methods" in captured.err
    code, captured = run_cli(
        ["--method", "orca", "--episodes", "2", "--quiet", "--out", tmp_path / "x", "--resume"], capsys
    )
    assert code == 2 and "nothing to resume" in captured.err


def test_a_resume_of_a_run_recorded_before_a_scenario_field_existed_compares_its_old_value(tmp_path, capsys):
    """``groups.spawn_clearance`` came after runs recorded their groups scenarios without it: such a run
    resumes as the value it ran with, "centre", and only as that (``groups-loose`` keeps it; the built-in
    ``groups`` has moved on to "formation", so its old runs are refused)."""
    out = tmp_path / "run"
    args = ["--method", "orca", "--scenario", "groups-loose", "--episodes", "1", "--quiet", "--out", out]
    assert run_cli(args, capsys)[0] == 0
    meta = json.loads((out / "run.json").read_text())
    assert meta["scenarios"][0]["config"]["humans"]["groups"].pop("spawn_clearance") == "centre"
    (out / "run.json").write_text(json.dumps(meta))  # as recorded before the field existed
    assert run_cli([*args, "--resume"], capsys)[0] == 0
    meta["scenarios"][0]["config"]["humans"]["groups"]["spawn_clearance"] = "formation"
    (out / "run.json").write_text(json.dumps(meta))
    code, captured = run_cli([*args, "--resume"], capsys)
    assert code == 2 and "scenarios" in captured.err

    groups = ["--method", "orca", "--scenario", "groups", "--episodes", "1", "--quiet", "--out", tmp_path / "g"]
    assert run_cli(groups, capsys)[0] == 0
    meta = json.loads((tmp_path / "g" / "run.json").read_text())
    assert meta["scenarios"][0]["config"]["humans"]["groups"].pop("spawn_clearance") == "formation"
    (tmp_path / "g" / "run.json").write_text(json.dumps(meta))
    code, captured = run_cli([*groups, "--resume"], capsys)
    assert code == 2 and "scenarios" in captured.err


def test_a_resume_may_add_methods_and_runs_only_theirs(tmp_path, capsys):
    out, fresh = tmp_path / "run", tmp_path / "fresh"
    base = ["--episodes", "3", "--seeds", "0", "1", "--quiet"]
    assert run_cli(["--method", "orca", *base, "--out", out], capsys)[0] == 0
    before = (out / "episodes.jsonl").read_bytes()
    assert run_cli(["--method", "orca", "sf", *base, "--out", out, "--resume"], capsys)[0] == 0
    after = (out / "episodes.jsonl").read_bytes()
    assert after.startswith(before)  # orca's episodes were kept, not rerun
    added = [json.loads(x) for x in after[len(before) :].splitlines()]
    assert {r["method"] for r in added} == {"sf"} and len(added) == 6
    assert run_cli(["--method", "orca", "sf", *base, "--out", fresh], capsys)[0] == 0
    assert (out / "summary.json").read_text() == (fresh / "summary.json").read_text()
    meta = json.loads((out / "run.json").read_text())
    assert meta["methods"] == ["orca", "sf"] and meta["methods_added"][0]["methods"] == ["sf"]
    code, captured = run_cli(["--method", "sf", *base, "--out", out, "--resume"], capsys)  # dropping one is refused
    assert code == 2 and "methods may only be added" in captured.err


def test_fallback_option_help_names_every_setting(capsys):
    from planners.fallback import FALLBACK_SETTINGS

    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert all(key in text for key in FALLBACK_SETTINGS), text


def test_fallback_options_reach_the_fallback_and_a_resume_must_repeat_them(tmp_path, capsys):
    """A fallback checking 8 steps ahead (2 s) hands over to the MPC more often than one checking 1; the
    setting is part of the run's description, so a resume without it is refused."""
    rates = {}
    for steps in (1, 8):
        out = tmp_path / f"check{steps}"
        args = ["--method", "orca+fallback", "--episodes", "2", "--quiet", "--out", out]
        assert run_cli([*args, "--fallback-option", f"check_steps={steps}"], capsys)[0] == 0
        records = EpisodeLog.read(out / "episodes.jsonl")
        rates[steps] = np.mean([r["fallback_rate"] for r in records])
        assert json.loads((out / "run.json").read_text())["method_options"]["fallback"] == {"check_steps": steps}
    assert rates[8] > rates[1] + 0.05, rates
    code, captured = run_cli([*args, "--resume"], capsys)
    assert code == 2 and "method_options" in captured.err


def test_the_fallback_follows_a_learned_policys_action_and_not_orcas():
    """The shipped defaults behind the results page: under a learned policy the MPC plans along the
    policy's action when it takes over (it collides less there), under ORCA along the route to the goal
    (ORCA's action guided it into more collisions; docs/mpc.md, "The MPC guided by the policy")."""
    from harness.methods import fallback_settings

    for learned in ("ours-gst+fallback", "ours-gst-bc-26m-anneal+fallback", "crowdnavpp+fallback", "rl+fallback"):
        assert fallback_settings(learned)["policy_guide"] == 1.0, learned
    for planner in ("orca+fallback", "sf+fallback", "orca-paper+fallback"):
        assert fallback_settings(planner)["policy_guide"] == 0.0, planner


def test_a_learned_policys_fallback_has_its_own_defaults_and_options_override_them(monkeypatch):
    """``NAME+fallback`` runs with ``fallback_settings``: ``LEARNED_FALLBACK`` over the fallback's defaults
    for learned policies (``ours-cv``, ``rl``), the plain defaults under any other planner, and
    ``--fallback-option`` over both; the planner made is the one described."""
    import harness.methods
    from harness.methods import fallback_settings, make_planner
    from planners.fallback import resolved_fallback_settings

    monkeypatch.setattr(harness.methods, "LEARNED_FALLBACK", {"policy_guide": 0.25, "check_steps": 4})
    plain = resolved_fallback_settings({})
    assert fallback_settings("orca+fallback") == plain
    assert fallback_settings("ours-cv+fallback") == {**plain, "policy_guide": 0.25, "check_steps": 4}
    assert fallback_settings("rl+fallback")["policy_guide"] == 0.25
    assert fallback_settings("ours-cv+fallback", {"check_steps": 6})["check_steps"] == 6
    learned, orca = (
        make_planner("ours-cv+fallback", {}),
        make_planner("orca+fallback", {"fallback": {"check_steps": 2}}),
    )
    assert (learned.policy_guide, learned.check_steps) == (0.25, 4)
    assert (orca.policy_guide, orca.check_steps) == (plain["policy_guide"], 2)


def test_a_policy_predictor_replaces_the_one_a_learned_policy_was_trained_with(tmp_path, capsys):
    """``ours-cv --policy-predictor gst`` drives the CV-trained policy on GST's predictions: the planners
    it makes carry GST (the fallback's MPC keeps its own), the episodes differ from the policy's own, and
    the option is part of the run's description."""
    from conformal.gst import GSTPredictor
    from harness.methods import make_planner

    planner = make_planner("ours-cv+fallback", {"policy_predictor": "gst"})
    assert isinstance(planner.policy.predictor, GSTPredictor)
    assert not isinstance(planner.mpc.predictor, GSTPredictor)
    assert make_planner("ours-cv", {}).predictor is None  # its own: CV
    paths = {}
    for predictor in (None, "gst"):
        out = tmp_path / str(predictor)
        extra = [] if predictor is None else ["--policy-predictor", predictor]
        args = ["--method", "ours-cv", "--scenario", "default", "--episodes", "3", "--quiet", "--out", out]
        assert run_cli([*args, *extra], capsys)[0] == 0
        paths[predictor] = [r["path_length"] for r in EpisodeLog.read(out / "episodes.jsonl")]
        options = json.loads((out / "run.json").read_text())["method_options"]
        assert options.get("policy_predictor") == predictor
    assert paths[None] != paths["gst"], paths


def _records(out: Path) -> list[tuple]:
    return sorted(
        (r["method"], r["episode"], r["outcome"], r["steps"], r["path_length"], r["itr"], r.get("fallback_rate"))
        for r in EpisodeLog.read(out / "episodes.jsonl")
    )


def test_batched_policies_give_the_same_episodes_whatever_shares_their_batch(tmp_path, capsys):
    """``--batch-policies`` runs a learned policy for the whole batch in one call a step (its pipeline, GST,
    its network), under the fallback too (each environment's own MPC checks the batch's proposal); an
    episode must not depend on which others share the batch: the same records for batches of 16 and of 3
    environments and on 2 workers (a GST policy, a CV one), and for a GST policy under the fallback in batches
    of 5 and 2, its counters included. The option is part of the run's description."""
    from harness.methods import make_planners
    from planners.fallback import BatchedSafetyFallback
    from rl.policy import BatchedRLPlanner

    planners, batched = make_planners("ours-gst-bc", 4, {"batch_policies": True})
    assert batched and isinstance(planners[0], BatchedRLPlanner) and planners[0].num_envs == 4
    planners, batched = make_planners("ours-gst-bc+fallback", 2, {"batch_policies": True})
    assert batched and isinstance(planners[0], BatchedSafetyFallback) and len(planners[0].fallbacks) == 2
    for methods, episodes, runs in (
        (
            ["ours-gst-bc", "ours-cv-bc"],
            16,
            {"16": ["--batch-size", "16"], "3": ["--batch-size", "3"], "w2": ["--workers", "2"]},
        ),
        (["ours-gst-bc+fallback"], 5, {"5": ["--batch-size", "5"], "2": ["--batch-size", "2"]}),
    ):
        records = {}
        for name, extra in runs.items():
            out = tmp_path / f"{methods[0]}-{name}"
            args = ["--method", *methods, "--episodes", episodes, "--batch-policies", "--quiet", *extra, "--out", out]
            assert run_cli(args, capsys)[0] == 0
            records[name] = _records(out)
            assert json.loads((out / "run.json").read_text())["method_options"]["batch_policies"] is True
        first, *others = records.values()
        assert len(first) == episodes * len(methods)
        assert all(other == first for other in others), methods
    assert any(r[-1] for r in first), "the MPC never took over"


def test_the_mpc_on_the_truth_runs_alone_and_under_a_batched_policy_and_is_recorded(tmp_path, capsys):
    """``--predictor truth`` (the crowd's true future, a diagnostic) runs the MPC alone, under the fallback
    and under a batched learned policy's fallback, the same episodes on 1 and 2 workers; the run records it.
    An authors' baseline, which plans on that future itself, runs under the fallback too (it used to stop
    with "pass futures")."""
    records = {}
    for name, extra in {"1": [], "2": ["--workers", "2"]}.items():
        out = tmp_path / f"truth-{name}"
        args = ["--method", "mpc", "orca+fallback", "--episodes", 4, "--quiet", "--predictor", "truth", *extra]
        assert run_cli([*args, "--out", out], capsys)[0] == 0
        records[name] = _records(out)
        assert json.loads((out / "run.json").read_text())["method_options"]["predictor"] == "truth"
    assert records["1"] == records["2"] and len(records["1"]) == 8
    out = tmp_path / "batched"
    args = ["--method", "ours-cv+fallback", "--episodes", 3, "--batch-policies", "--quiet", "--predictor", "truth"]
    assert run_cli([*args, "--out", out], capsys)[0] == 0
    assert len(_records(out)) == 3
    out = tmp_path / "paper"
    args = ["--method", "orca-paper+fallback", "sf-paper+fallback", "--episodes", 2, "--quiet", "--out", out]
    assert run_cli(args, capsys)[0] == 0
    assert len(_records(out)) == 4


def test_a_resume_refuses_records_made_with_other_mpc_settings(tmp_path, capsys):
    """A default changed in the code since the run began (here: the run.json says the evasion gap was 0.2)
    would mix two MPCs in one table: refused, naming the setting, and nothing is written. A run whose
    records do not depend on the MPC resumes, and a setting the run never recorded is recorded now."""

    def edit_run(out, change):
        meta = json.loads((out / "run.json").read_text())
        change(meta["resolved_configs"])
        (out / "run.json").write_text(json.dumps(meta))

    mpc_run, orca_run = tmp_path / "mpc", tmp_path / "orca"
    base = ["--episodes", "1", "--seeds", "0", "--quiet"]
    assert run_cli(["--method", "orca", "mpc", *base, "--out", mpc_run], capsys)[0] == 0
    edit_run(mpc_run, lambda c: c["mpc"].update(evasion_gap=0.2))
    before = (mpc_run / "run.json").read_text()
    code, captured = run_cli(["--method", "orca", "mpc", *base, "--out", mpc_run, "--resume"], capsys)
    lines = captured.err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "mpc.evasion_gap: 0.2 -> 0.1" in lines[0], captured.err
    assert (mpc_run / "run.json").read_text() == before

    assert run_cli(["--method", "orca", *base, "--out", orca_run], capsys)[0] == 0
    edit_run(orca_run, lambda c: (c["mpc"].update(evasion_gap=0.2), c["mpc"].pop("evasion_rule")))
    assert run_cli(["--method", "orca", *base, "--out", orca_run, "--resume"], capsys)[0] == 0
    resolved = json.loads((orca_run / "run.json").read_text())["resolved_configs"]["mpc"]
    assert resolved["evasion_gap"] == 0.1 and resolved["evasion_rule"] == "latest-breach"


def test_only_settings_a_methods_mpc_reads_refuse_its_records():
    """``mpc-cost`` runs without the evasion check and with its own slack prices: a changed evasion rule or
    slack decay makes none of its plans differ, so its records resume; ``mpc``'s and every fallback's do
    not (the fallback's MPC is the plain one, whatever it wraps). A setting both read refuses both."""
    import copy

    from harness.cli import _resolved_configs, config_changes

    now = json.loads(json.dumps(_resolved_configs(["mpc"], {"predictor": None, "mpc": {}})))
    then = copy.deepcopy(now)
    then["mpc"].update(evasion_rule="worst-gap", slack_decay=0.6)
    records = [{"method": m} for m in ("mpc-cost", "mpc", "mpc-cost+fallback", "orca")]
    assert config_changes(then, now, records[:1]) == []
    assert config_changes(then, now, records) == [
        "mpc.evasion_rule: 'worst-gap' -> 'latest-breach' (mpc, mpc-cost+fallback)",
        "mpc.slack_decay: 0.6 -> 0.4 (mpc, mpc-cost+fallback)",
    ]
    then["mpc"]["margin"] = 0.1
    assert config_changes(then, now, records[:1]) == ["mpc.margin: 0.1 -> 0.05 (mpc-cost)"]
    # with --mpc-option evasion=true, mpc-cost reads the evasion settings too
    now = json.loads(json.dumps(_resolved_configs(["mpc"], {"predictor": None, "mpc": {"evasion": True}})))
    then = copy.deepcopy(now)
    then["mpc"]["evasion_rule"] = "worst-gap"
    changes = config_changes(then, now, records[:1], {"evasion": True})
    assert changes == ["mpc.evasion_rule: 'worst-gap' -> 'latest-breach' (mpc-cost)"]


def test_a_changed_dtaci_setting_refuses_every_record_and_a_list_equal_to_a_tuple_does_not():
    """DtACI's settings shape every method's observation or disks, so a change refuses any record; values
    are compared as run.json holds them (a tuple today equals the list a run wrote)."""
    from harness.cli import _resolved_configs, config_changes

    now = _resolved_configs(["orca"], {"predictor": None, "mpc": {}})
    then = json.loads(json.dumps(now))
    assert config_changes(then, now, [{"method": "orca"}]) == []
    then["dtaci"].update(alpha=0.2, gammas=[0.05, 0.1])
    assert config_changes(then, now, [{"method": "orca"}]) == [
        "dtaci.alpha: 0.2 -> 0.1",
        "dtaci.gammas: [0.05, 0.1] -> [0.05, 0.1, 0.2]",
    ]
    assert config_changes(then, now, []) == []  # no records, nothing made with the old settings


def test_a_setting_added_since_a_run_counts_with_the_value_runs_had_before_it():
    """A run recorded before ``evasion_top_speed`` existed ran with it off: today's default (off) resumes it;
    a default turned on would not, though the run never named the setting."""
    import copy

    from harness.cli import _resolved_configs, config_changes

    now = json.loads(json.dumps(_resolved_configs(["mpc"], {"predictor": None, "mpc": {}})))
    then = copy.deepcopy(now)
    del then["mpc"]["evasion_top_speed"]
    records = [{"method": "mpc"}, {"method": "orca+fallback"}, {"method": "orca"}]
    assert config_changes(then, now, records) == []
    now["mpc"]["evasion_top_speed"] = 1.5
    assert config_changes(then, now, records) == ["mpc.evasion_top_speed: 0.0 -> 1.5 (mpc, orca+fallback)"]
    assert config_changes(then, now, records[2:]) == []  # orca reads no MPC setting


def test_a_run_that_recorded_no_fallback_settings_counts_with_the_defaults_it_ran_with():
    """run.json records each ``+fallback`` method's settings; a run made before it did ran with
    ``SETTINGS_BEFORE_RECORDING`` (under its ``--fallback-option``), whatever the method: the same settings
    today resume it, a changed one refuses the records of the methods it changed (naming the setting and
    them) and no other method's, and a recorded method's settings are taken as they are."""
    import copy

    from harness.cli import _resolved_configs, config_changes
    from harness.methods import fallback_settings
    from planners.fallback import SETTINGS_BEFORE_RECORDING

    methods = ["orca+fallback", "ours-cv+fallback", "orca"]
    now = json.loads(json.dumps(_resolved_configs(methods, {"predictor": None, "mpc": {}})))
    assert set(now["fallback"]) == {"orca+fallback", "ours-cv+fallback"}
    assert now["fallback"]["ours-cv+fallback"] == fallback_settings("ours-cv+fallback")
    assert set(now["fallback"]["orca+fallback"]) == set(SETTINGS_BEFORE_RECORDING)
    now["fallback"] = {m: dict(SETTINGS_BEFORE_RECORDING) for m in now["fallback"]}  # today as the unrecorded ...
    then = copy.deepcopy(now)
    del then["fallback"]
    records = [{"method": m} for m in methods]
    assert config_changes(then, now, records) == []
    changed = copy.deepcopy(now)  # ... and then the learned policy's guide changed
    changed["fallback"]["ours-cv+fallback"]["policy_guide"] = 1.0
    assert config_changes(then, changed, records) == ["fallback.policy_guide: 0.0 -> 1.0 (ours-cv+fallback)"]
    assert config_changes(then, changed, records[:1] + records[2:]) == []  # orca's fallback and orca: unchanged
    assert config_changes(then, changed, records[1:2], fallback_options={"policy_guide": 1.0}) == []
    given = json.loads(json.dumps(_resolved_configs(methods, {"mpc": {}, "fallback": {"check_steps": 6}})))
    assert all(settings["check_steps"] == 6 for settings in given["fallback"].values())
    given["fallback"] = {m: {**settings, "check_steps": 6} for m, settings in now["fallback"].items()}
    assert config_changes(now, given, records) == ["fallback.check_steps: 3 -> 6 (orca+fallback, ours-cv+fallback)"]


def test_resuming_a_fallback_run_made_before_a_default_changed_is_refused(tmp_path, capsys, monkeypatch):
    """End to end: a ``+fallback`` run whose run.json has no fallback settings, resumed by code whose
    default differs from what such runs ran with, exits 2 naming the setting; --rerun runs it again."""
    import planners.fallback

    out = tmp_path / "run"
    base = ["--method", "orca+fallback", "--episodes", "1", "--seeds", "0", "--quiet", "--out", out]
    assert run_cli(base, capsys)[0] == 0
    meta = json.loads((out / "run.json").read_text())
    today = planners.fallback.resolved_fallback_settings({})["policy_guide"]
    assert meta["resolved_configs"]["fallback"]["orca+fallback"]["policy_guide"] == today
    del meta["resolved_configs"]["fallback"]
    (out / "run.json").write_text(json.dumps(meta))
    monkeypatch.setitem(planners.fallback.SETTINGS_BEFORE_RECORDING, "policy_guide", 0.5)
    code, captured = run_cli([*base, "--resume"], capsys)
    assert code == 2 and f"fallback.policy_guide: 0.5 -> {today!r} (orca+fallback)" in captured.err
    assert run_cli([*base, "--resume", "--rerun", "orca+fallback"], capsys)[0] == 0


def test_rerun_drops_one_methods_episodes_and_runs_them_with_todays_settings(tmp_path, capsys):
    """After a change to the MPC's defaults (here: the run says its evasion gap was 0.2), ``--rerun mpc``
    keeps orca's episodes as they were, reruns mpc's, and the run then equals a fresh one."""
    out, fresh = tmp_path / "run", tmp_path / "fresh"
    base = ["--method", "orca", "mpc", "--episodes", "2", "--seeds", "0", "--quiet"]
    assert run_cli([*base, "--out", out], capsys)[0] == 0
    meta = json.loads((out / "run.json").read_text())
    meta["resolved_configs"]["mpc"]["evasion_gap"] = 0.2
    (out / "run.json").write_text(json.dumps(meta))
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    for record in records:  # mpc's episodes as the old MPC might have ended them
        if record["method"] == "mpc":
            record["outcome"], record["path_length"] = "timeout", 99.0
    (out / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    orca_lines = [line for line in (out / "episodes.jsonl").read_text().splitlines() if '"method": "orca"' in line]
    assert len(orca_lines) == 2
    assert run_cli([*base, "--out", out, "--resume"], capsys)[0] == 2  # refused: it would mix two MPCs
    assert run_cli([*base, "--out", out, "--resume", "--rerun", "mpc"], capsys)[0] == 0
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert lines[:2] == orca_lines and len(lines) == 4  # orca's kept, not rerun; mpc's written again
    assert run_cli([*base, "--out", fresh], capsys)[0] == 0
    assert (out / "summary.json").read_text() == (fresh / "summary.json").read_text()
    meta = json.loads((out / "run.json").read_text())
    assert [(r["methods"], r["episodes_dropped"]) for r in meta["reruns"]] == [(["mpc"], 2)]
    assert meta["resolved_configs"]["mpc"]["evasion_gap"] == 0.1


def test_rerun_scenario_runs_a_changed_scenario_again_and_keeps_the_others(tmp_path, capsys):
    """After a change to a scenario (here its groups' spawn rule), a plain resume is refused; ``--rerun-scenario``
    drops that scenario's episodes of every method, runs them with the new config (which run.json then
    holds), keeps the other scenarios' episodes, and the run then equals a fresh one."""
    lines = (
        "name: lines\ndescription: groups, spawned by RULE\nbase: groups\nhumans: {groups: {spawn_clearance: RULE}}\n"
    )
    scenario = tmp_path / "lines.yaml"
    scenario.write_text(lines.replace("RULE", "centre"))
    out, fresh = tmp_path / "run", tmp_path / "fresh"
    base = ["--method", "orca", "--scenario", "default", scenario, "--episodes", "2", "--seeds", "0", "--quiet"]
    assert run_cli([*base, "--out", out], capsys)[0] == 0
    default_lines = [x for x in (out / "episodes.jsonl").read_text().splitlines() if '"scenario": "default"' in x]
    scenario.write_text(lines.replace("RULE", "formation"))
    code, captured = run_cli([*base, "--out", out, "--resume"], capsys)
    assert code == 2 and "scenarios" in captured.err
    code, captured = run_cli([*base, "--out", out, "--resume", "--rerun-scenario", "default"], capsys)
    assert code == 2 and "scenarios" in captured.err  # the changed one is not named: still refused
    assert run_cli([*base, "--out", out, "--resume", "--rerun-scenario", scenario], capsys)[0] == 0
    after = (out / "episodes.jsonl").read_text().splitlines()
    assert after[:2] == default_lines and len(after) == 4
    assert run_cli([*base, "--out", fresh], capsys)[0] == 0
    assert (out / "summary.json").read_text() == (fresh / "summary.json").read_text()
    meta = json.loads((out / "run.json").read_text())
    assert meta["scenarios"][1]["config"]["humans"]["groups"]["spawn_clearance"] == "formation"
    assert [(r["scenarios"], r["episodes_dropped"]) for r in meta["reruns"]] == [(["lines"], 2)]
    assert run_cli([*base, "--out", out, "--resume"], capsys)[0] == 0  # now the run is of the new config
    code, captured = run_cli([*base, "--out", tmp_path / "new", "--rerun-scenario", scenario], capsys)
    assert code == 2 and "--rerun-scenario is for --resume" in captured.err


def test_a_resume_takes_a_scenarios_new_description_and_refuses_its_new_settings(tmp_path, capsys):
    """A scenario's description is prose: rewording it (a corrected figure) changes no episode, so a resume
    accepts it and run.json then holds the new text; a changed setting is still refused."""
    text = "name: walk\ndescription: 'DESCRIPTION'\nhumans: {num: NUM}\n"
    scenario = tmp_path / "walk.yaml"
    scenario.write_text(text.replace("DESCRIPTION", "calibrated: SR 53.20").replace("NUM", "4"))
    out = tmp_path / "run"
    args = ["--method", "orca", "--scenario", scenario, "--episodes", "1", "--quiet", "--out", out]
    assert run_cli(args, capsys)[0] == 0
    scenario.write_text(text.replace("DESCRIPTION", "calibrated: SR 52.88").replace("NUM", "4"))
    assert run_cli([*args, "--resume"], capsys)[0] == 0
    assert json.loads((out / "run.json").read_text())["scenarios"][0]["description"] == "calibrated: SR 52.88"
    scenario.write_text(text.replace("DESCRIPTION", "calibrated: SR 52.88").replace("NUM", "5"))
    code, captured = run_cli([*args, "--resume"], capsys)
    assert code == 2 and "scenarios" in captured.err


def test_resume_after_a_torn_write_gives_the_uninterrupted_result(tmp_path):
    full, cut = tmp_path / "full", tmp_path / "cut"
    args = ["--method", "orca", "sf", "--episodes", "5", "--seeds", "0", "1", "--quiet"]
    assert main(args + ["--out", str(full)]) == 0
    shutil.copytree(full, cut)
    (cut / "summary.json").unlink()
    lines = (cut / "episodes.jsonl").read_bytes().splitlines(keepends=True)
    (cut / "episodes.jsonl").write_bytes(b"".join(lines[:7]) + lines[7][:25])  # killed mid-line
    assert main(args + ["--out", str(cut), "--resume"]) == 0
    assert (cut / "summary.json").read_text() == (full / "summary.json").read_text()
    assert len(EpisodeLog.read(cut / "episodes.jsonl")) == 20


def test_killed_run_keeps_complete_lines_and_resumes(tmp_path, wait_for_lines):
    out = tmp_path / "killed"
    args = [
        sys.executable,
        "-m",
        "harness.cli",
        "--method",
        "orca",
        "--scenario",
        "default",
        "--episodes",
        "400",
        "--quiet",
        "--batch-size",
        "8",
        "--out",
        str(out),
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        args, cwd=Path(__file__).parents[1], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    log = out / "episodes.jsonl"
    wait_for_lines(log, 20, timeout=120, poll=0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    kept = EpisodeLog.read(log)
    assert 20 <= len(kept) < 400
    assert all(r["outcome"] in ("success", "collision", "timeout") for r in kept)
    resumed = subprocess.run(args + ["--resume"], cwd=Path(__file__).parents[1], capture_output=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr.decode()
    final = EpisodeLog.read(log)
    assert len(final) == 400 and len({(r["seed"], r["episode"]) for r in final}) == 400
    invocations = json.loads((out / "run.json").read_text())["invocations"]  # the interrupted one's time counts
    assert [i.get("exit_status") for i in invocations] == [130, None], invocations
    assert invocations[0]["wall_s"] > 0 and sum(i["episodes_run"] for i in invocations) == 400


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return kids


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads child processes from Linux's /proc")
def test_workers_exit_when_the_parent_is_killed(tmp_path, wait_for_lines):
    out = tmp_path / "orphans"
    args = [
        sys.executable,
        "-m",
        "harness.cli",
        "--method",
        "orca",
        "--episodes",
        "4000",
        "--workers",
        "2",
        "--quiet",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(args, cwd=Path(__file__).parents[1], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = out / "episodes.jsonl"
    wait_for_lines(log, 4, timeout=120, poll=0.05)
    workers = [c for c in _children(proc.pid) if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
    assert len(workers) == 2
    proc.kill()  # SIGKILL: no chance to stop them
    proc.wait(timeout=30)

    def running(pid: int) -> bool:
        try:
            return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
        except OSError:
            return False

    deadline = time.time() + 30
    while time.time() < deadline and any(running(w) for w in workers):
        time.sleep(0.1)
    assert not [w for w in workers if running(w)], "workers outlived their parent"


def test_render_writes_png_gif_mp4(tmp_path):
    out = tmp_path / "render"
    assert main(["--method", "orca", "--episodes", "2", "--render", "1", "--quiet", "--out", str(out)]) == 0
    names = sorted(p.name for p in (out / "renders").iterdir())
    assert names == [
        "orca__default__seed0__ep00000.gif",
        "orca__default__seed0__ep00000.mp4",
        "orca__default__seed0__ep00000.png",
    ]
    assert all((out / "renders" / n).stat().st_size > 1000 for n in names)


def test_list_and_console_script(capsys):
    assert main(["--list"]) == 0
    listed = capsys.readouterr().out
    assert "orca" in listed and "groups" in listed
    assert shutil.which("evaluate") is not None


def test_missing_extras_are_one_line_before_anything_is_written(tmp_path, capsys, monkeypatch):
    import common.extras
    from harness import entry

    monkeypatch.setitem(common.extras.EXTRAS, "rl", ("no_such_module_for_rl",))
    monkeypatch.setitem(common.extras.EXTRAS, "mpc", ("no_such_module_for_mpc",))
    for args, extra in (
        (["--method", "mpc"], "[mpc]"),
        (["--method", "orca+fallback"], "[mpc]"),
        (["--method", "ours-cv"], "[rl]"),
        (["--method", "orca", "--predictor", "gst"], "[rl]"),
    ):
        out = tmp_path / "never"
        code, captured = run_cli(args + ["--out", out], capsys)
        lines = captured.err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and extra in lines[0] and "pip install" in lines[0], captured.err
        assert not out.exists()
    for command in (entry.gst_train, entry.gst_eval, entry.train):
        monkeypatch.setattr(sys, "argv", ["x", "--help"])
        assert command() == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "[rl] extra" in err[0]


def test_an_unshipped_learned_method_is_one_line_with_the_train_command(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("rl.policy.POLICY_DIR", tmp_path / "no-policies")
    for method, command, evaluate in (
        ("ours-gst", "train --method ours-gst --set total_steps=10000000", "--method rl --checkpoint"),
        ("ours-cv-limit1.2+fallback", "train --method ours-cv --set cost_limit=1.2 total_steps", "rl+fallback"),
        ("ours-cv-visible", "train --method ours-cv --set env.scenario=default+visible", "--method rl "),
        ("ours-cv-20m", "train --method ours-cv --set total_steps=20000000 --out", "--method rl "),
        ("ours-gst-20m+fallback", "train --method ours-gst --set total_steps=20000000 --out", "rl+fallback"),
        ("ours-gst-20m-anneal", "--set total_steps=20000000 anneal_lr=true anneal_from_step=17633280 --out", "rl "),
        ("ours-cv-20m-anneal", "ours-cv --set total_steps=20000000 anneal_lr=true anneal_from_step=17633280", "rl "),
        ("ours-gst-26m-anneal", "ours-gst --set total_steps=26000000 anneal_lr=true anneal_from_step=22824960", "rl "),
        ("rl-noaci-20m-anneal", "rl-noaci --set total_steps=20000000 anneal_lr=true anneal_from_step=1763", "rl "),
        ("rl-aci-20m-anneal", "rl-aci --set total_steps=20000000 anneal_lr=true anneal_from_step=1763", "rl "),
        ("crowdnavpp-20m-anneal+fallback", "crowdnavpp --set total_steps=20000000 anneal_lr=true", "rl+fallback"),
        ("ours-cv-stdadv", "train --method ours-cv --set cost_advantage=standardise total_steps", "--method rl "),
        (
            "ours-gst-bc",
            "ours-gst --set bc.rounds=24 critic_warmup=10 log_std_init=-1.0 total_steps=10000000 "
            "anneal_lr=true anneal_from_step=6900480 --out",
            "--method rl ",
        ),
        ("ours-cv-bc+fallback", "ours-cv --set bc.rounds=24", "rl+fallback"),
        (
            "ours-gst-bc-20m-anneal",
            "ours-gst --set bc.rounds=24 critic_warmup=10 log_std_init=-1.0 total_steps=20000000 "
            "anneal_lr=true anneal_from_step=17633280 --out",
            "--method rl ",
        ),
        ("ours-cv-anneal", "ours-cv --set total_steps=10000000 anneal_lr=true anneal_from_step=6900480 --out", "rl "),
        (
            "ours-gst-bc-26m-anneal+fallback",
            "ours-gst --set bc.rounds=24 critic_warmup=10 log_std_init=-1.0 total_steps=26000000 "
            "anneal_lr=true anneal_from_step=22824960 --out",
            "rl+fallback",
        ),
        (
            "ours-gst-bc-28m-anneal",
            "anneal_from_step=22824960 --out runs/train/ours-gst-bc-26m-anneal, then cp -r "
            "runs/train/ours-gst-bc-26m-anneal runs/train/ours-gst-bc-28m-anneal and "
            "train --resume runs/train/ours-gst-bc-28m-anneal --set "
            "total_steps=28000000 anneal_lr=true anneal_from_step=20000000",
            "--method rl ",
        ),
        (
            "ours-gst-bc-30m-anneal+fallback",
            "anneal_from_step=20000000, then cp -r runs/train/ours-gst-bc-28m-anneal "
            "runs/train/ours-gst-bc-30m-anneal and train --resume runs/train/ours-gst-bc-30m-anneal --set "
            "total_steps=30000000 anneal_lr=true anneal_from_step=22000000",
            "rl+fallback",
        ),
        (
            "ours-gst-bc-30m-swa",
            "total_steps=30000000 anneal_lr=true anneal_from_step=22000000, then python -m rl.average "
            "ours-gst-bc-30m-swa runs/train/ours-gst-bc-26m-anneal runs/train/ours-gst-bc-28m-anneal "
            "runs/train/ours-gst-bc-30m-anneal --dest runs/train`",
            "--method rl ",
        ),
        (
            "ours-cv-bc-wide+fallback",
            "train --method ours-cv --set network=wide bc.rounds=24 critic_warmup=10 log_std_init=-1.0 "
            "total_steps=10000000 anneal_lr=true anneal_from_step=6900480 --out runs/train/ours-cv-bc-wide`",
            "rl+fallback",
        ),
        (
            "ours-gst-bc-wide",
            "train --method ours-gst --set network=wide bc.rounds=24 critic_warmup=10 log_std_init=-1.0 "
            "total_steps=10000000 anneal_lr=true anneal_from_step=6900480 --out runs/train/ours-gst-bc-wide`",
            "--method rl ",
        ),
        (
            "ours-cv-bc-wide-fixedstd+fallback",
            "train --method ours-cv --set network=wide learn_std=false bc.rounds=24 critic_warmup=10 "
            "log_std_init=-1.0 total_steps=10000000 anneal_lr=true anneal_from_step=6900480 "
            "--out runs/train/ours-cv-bc-wide-fixedstd`",
            "rl+fallback",
        ),
    ):
        out = tmp_path / "never"
        code, captured = run_cli(["--method", "orca", method, "--out", out], capsys)
        lines = captured.err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and f"no shipped policy for {method}" in lines[0], captured.err
        assert command in lines[0] and evaluate in lines[0], lines[0]
        assert not out.exists()


def test_a_second_evaluate_on_the_same_run_is_refused_and_duplicates_count_once(tmp_path, capsys):
    from harness.records import RunLock

    out = tmp_path / "run"
    args = ["--method", "orca", "--episodes", "3", "--quiet", "--out", out]
    assert run_cli(args, capsys)[0] == 0
    lock = RunLock(out)
    assert lock.acquire()  # as if another evaluate were running there
    code, captured = run_cli(args + ["--resume"], capsys)
    assert code == 2 and "another evaluate is writing" in captured.err
    lock.release()
    log = out / "episodes.jsonl"
    log.write_text(log.read_text() * 2)  # every episode written twice (two writers, an old bug)
    assert len(EpisodeLog.read(log)) == 3
    summary = json.loads((out / "summary.json").read_text())
    assert run_cli(args + ["--resume"], capsys)[0] == 0
    assert json.loads((out / "summary.json").read_text()) == summary


def test_frames_hide_the_outcome_until_reached_and_show_who_drives():
    from sim.render import _title
    from sim.trajectory import Trajectory

    T = 4
    traj = Trajectory(
        robot_pos=np.zeros((T + 1, 2)),
        robot_vel=np.zeros((T + 1, 2)),
        human_pos=np.zeros((T + 1, 1, 2)),
        human_radius=np.full((T + 1, 1), 0.3),
        human_id=np.zeros((T + 1, 1), int),
        human_visible=np.ones((T + 1, 1), bool),
        goal=np.ones(2),
        robot_radius=0.3,
        dt=0.25,
        outcome="collision",
    )
    assert "collision" not in _title(traj, 2, "") and "running" in _title(traj, 2, "")
    assert "collision" in _title(traj, T, "")
    traj.extras["intervened"] = np.array([False, True, True, False])
    assert "driving: MPC" in _title(traj, 1, "") and "driving: policy" in _title(traj, 3, "")


def test_tables_fit_80_columns_with_every_number_whole(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", "80")
    assert (
        main(
            [
                "--method",
                "orca",
                "orca+fallback",
                "--episodes",
                "3",
                "--seeds",
                "0",
                "1",
                "--quiet",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines() if "±" in line]
    assert lines and max(len(line) for line in out.splitlines()) <= 80
    assert all("…" not in line for line in lines)  # nothing cut
    assert main(["--list"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert max(len(line) for line in listed) <= 80
    assert any(line.startswith(" " * 10) for line in listed)  # wrapped descriptions hang under their text


@pytest.mark.parametrize(
    "command", ["evaluate", "coverage-report", "gst-data", "gst-eval", "gst-train", "train", "deploy"]
)
def test_every_option_of_every_command_is_described_in_plain_text(command):
    import shutil

    exe = shutil.which(command)
    assert exe, f"{command} is not installed as a console script"
    result = subprocess.run(
        [exe, "--help"], capture_output=True, text=True, timeout=120, env={**os.environ, "COLUMNS": "200"}
    )
    assert result.returncode == 0, result.stderr
    assert "``" not in result.stdout and ":class:" not in result.stdout
    lines = result.stdout.splitlines()
    bare = []
    for i, line in enumerate(lines):
        if not line.startswith("  --"):
            continue
        name, *rest = line.split()
        described_here = len(line) > 24 and line[24:].strip() and not line[24:].lstrip().startswith(("[", "{"))
        described_below = i + 1 < len(lines) and lines[i + 1].startswith(" " * 8) and lines[i + 1].strip()
        if not (described_here or described_below):
            bare.append(name)
    assert any(line.startswith("  --") for line in lines)
    assert not bare, f"{command}: options without a description: {bare}"
    version = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=120)
    assert version.returncode == 0 and "conformal-crowdnav" in version.stdout

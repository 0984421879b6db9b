"""Smoke runs of the conformal commands: coverage-report, gst-data, gst-eval; MPC methods in evaluate."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harness import coverage, gst_data
from harness.cli import main as evaluate


def test_coverage_report_writes_json_and_plot(tmp_path, capsys):
    code = coverage.main(
        [
            "--scenario",
            "default",
            "--predictor",
            "cv",
            "--loss",
            "quantile",
            "paper",
            "--episodes",
            "6",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "DtACI coverage" in out and "loss=paper" in out
    payload = json.loads((tmp_path / "coverage.json").read_text())
    assert len(payload["results"]) == 2
    for result in payload["results"]:
        assert len(result["coverage"]) == 5 and all(0.5 < c <= 1.0 for c in result["coverage"])
        assert all(s > 0 for s in result["scores"])
    assert (tmp_path / "trace__default__cv__quantile.png").stat().st_size > 1000


@pytest.mark.parametrize(
    "args, message",
    [
        (["--episodes", "0"], "--episodes must be positive"),
        (["--predictor", "oracle"], "unknown predictor"),
        (["--scenario", "moon"], "unknown scenario"),
        (["--alpha", "1.5"], "--alpha"),
    ],
)
def test_coverage_report_bad_input(capsys, args, message):
    assert coverage.main(args) == 2
    assert message in capsys.readouterr().err


def test_gst_data_writes_windows(tmp_path):
    out = tmp_path / "w.npz"
    assert gst_data.main(["--episodes", "3", "--seed", "9", "--out", str(out)]) == 0
    with np.load(out) as data:
        assert data["obs_pos"].shape[1:] == (20, 5, 2) and data["fut_valid"].shape[1:] == (20, 5)
        meta = json.loads(str(data["meta"]))
    assert meta["episodes"] == 3 and meta["scenario"]["name"] == "default"


def test_evaluate_mpc_methods(tmp_path, capsys):
    code = evaluate(
        [
            "--method",
            "mpc",
            "orca+fallback",
            "--episodes",
            "3",
            "--quiet",
            "--out",
            str(tmp_path / "r"),
            "--mpc-option",
            "horizon=6",
            "--save-trajectories",
        ]
    )
    assert code == 0, capsys.readouterr().err
    records = [json.loads(line) for line in (tmp_path / "r" / "episodes.jsonl").read_text().splitlines()]
    assert {r["method"] for r in records} == {"mpc", "orca+fallback"}
    assert all("mpc_mean_solve_ms" in r for r in records if r["method"] == "mpc")
    assert all("fallback_rate" in r for r in records if r["method"] == "orca+fallback")
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["mpc"]["default"]["diagnostics"]["mpc_failure_rate"] == 0.0  # every solve succeeded
    assert all(r.get("mpc_failure_rate", 0.0) == 0.0 for r in records)
    run = json.loads((tmp_path / "r" / "run.json").read_text())
    assert run["method_options"]["mpc"] == {"horizon": 6}
    traj = np.load(sorted((tmp_path / "r" / "trajectories").glob("mpc__*.npz"))[0])
    assert traj["extra_plan"].shape[1:] == (6, 2) and traj["extra_disk_radii"].shape[1:] == (20, 5)


def test_evaluate_exits_3_and_warns_when_the_mpc_keeps_failing(tmp_path, capsys, monkeypatch):
    from planners.mpc.osqp_backend import OSQPMPC
    from planners.mpc.problem import failed_result

    def failing(self, data, guess=None):
        return failed_result("injected failure", 0, 0.0, self.N, self.H)

    monkeypatch.setattr(OSQPMPC, "solve", failing)
    code = evaluate(["--method", "mpc", "--episodes", "2", "--quiet", "--out", str(tmp_path / "f")])
    err = capsys.readouterr().err
    assert code == 3 and "the MPC failed to solve on 100.00 %" in err
    assert (tmp_path / "f" / "summary.json").exists()  # the results are still written


def test_evaluate_rejects_bad_mpc_options(tmp_path, capsys):
    assert evaluate(["--method", "mpc", "--mpc-option", "horizon", "--out", str(tmp_path / "x")]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    assert evaluate(["--method", "teleport+fallback", "--out", str(tmp_path / "x")]) == 2
    assert "unknown method" in capsys.readouterr().err


def test_mpc_methods_pick_their_back_end_and_options_still_override():
    from harness.methods import make_planner

    fatrop = make_planner("mpc-fatrop")
    assert fatrop.backend == "casadi" and fatrop.config.nlp_solver == "fatrop"
    override = make_planner("mpc-fatrop", {"mpc": {"nlp_solver": "ipopt", "horizon": 6}})
    assert override.config.nlp_solver == "ipopt" and override.config.horizon == 6
    assert make_planner("mpc-casadi").config.nlp_solver == "ipopt" and make_planner("mpc").backend == "osqp"


def test_mpc_summaries_do_not_depend_on_the_worker_count(tmp_path):
    base = [
        "--method",
        "mpc",
        "mpc-fatrop",
        "mpc-gst",
        "--scenario",
        "rushing",
        "--episodes",
        "3",
        "--seeds",
        "0",
        "1",
        "--quiet",
        "--batch-size",
        "2",
    ]
    assert evaluate(base + ["--out", str(tmp_path / "one"), "--workers", "1"]) == 0
    assert evaluate(base + ["--out", str(tmp_path / "two"), "--workers", "2"]) == 0
    one, two = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("one", "two"))
    for summary in (one, two):  # solve times differ from run to run; the outcomes may not
        for method in summary.values():
            for entry in method.values():
                entry.pop("diagnostics")
    assert one == two

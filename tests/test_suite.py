"""`evaluate --suite paper` and its results page."""

from __future__ import annotations

import json
import lzma
import shutil

import numpy as np
import pytest

from harness.cli import _grows, main
from harness.records import EpisodeLog, episode_key
from harness.report import _paper_cell, bootstrap_interval, cross_section, scaling_section, sweep_section


def test_bootstrap_interval_matches_the_normal_approximation():
    rng = np.random.default_rng(3)
    values = rng.random(2000) < 0.3
    lo, hi = bootstrap_interval(values)
    p, half = values.mean(), 1.96 * np.sqrt(values.mean() * (1 - values.mean()) / len(values))
    assert lo < p < hi
    assert abs(lo - (p - half)) < 0.004 and abs(hi - (p + half)) < 0.004
    assert bootstrap_interval(np.ones(50)) == (1.0, 1.0)
    assert bootstrap_interval(values) == (lo, hi)  # the page is reproducible


def test_paper_cells_name_the_row_and_only_the_figures_we_hold():
    assert _paper_cell("default", "orca-paper") == ("ORCA", "67.84 / 27.52")
    assert _paper_cell("groups", "sf-paper") == ("SF", "— / 97.40")
    assert _paper_cell("rushing", "orca-paper") == ("ORCA", "not in our notes")
    assert _paper_cell("default", "ours-cv+fallback") == ("—", "—")
    assert _paper_cell("default", "mpc") == ("—", "—")


def test_scaling_section_against_the_ideal_line():
    text = scaling_section(
        {"method": "mpc", "scenario": "default", "episodes": 8, "cpus": 2, "episodes_per_s": {"1": 2.0, "2": 3.0}},
        episodes_total=1200,
    )
    assert "| 2 | 3.00 | 4.00 | 75 % |" in text
    assert "1 machine x 2 CPUs 5.0 min" in text  # 1200 episodes at 2 per s per CPU on 2 CPUs


def test_scaling_section_shows_each_timing_beside_the_median():
    text = scaling_section(
        {
            "method": "mpc",
            "scenario": "default",
            "episodes": 8,
            "cpus": 2,
            "episodes_per_s": {"1": 2.0, "2": 3.0},
            "episodes_per_s_rounds": {"1": [1.0, 2.0, 2.5], "2": [3.0, 4.0, 2.0]},
        },
        episodes_total=1200,
    )
    assert "the median of 3 timings of 8 episodes per point" in text
    assert "| 2 | 3.00 | 3.00, 4.00, 2.00 | 4.00 | 75 % |" in text


def test_sweep_section_orders_the_cost_limits_and_shows_each_scenario():
    policies = {
        "ours-cv": {"cost_limit": 0.4, "final_cost": 0.9, "final_lambda": 2.8},
        "ours-cv-limit0.8": {"cost_limit": 0.8, "final_cost": 1.2, "final_lambda": 1.0},
        "ours-cv-limit0.2": {"cost_limit": 0.2, "final_cost": None, "final_lambda": 4.0},
        "rl-aci": {"cost_limit": 0.4, "final_cost": 2.0, "final_lambda": 0.0},
        "ours-cv-visible": {"cost_limit": 0.4, "final_cost": 1.0, "final_lambda": 2.0},  # not a sweep point
    }
    summary = {
        "ours-cv": {"default": {"sr": 0.835, "cr": 0.15, "nt": 20.18, "itr": 0.033}, "sf": {"sr": 0.9, "cr": 0.1}},
        "ours-cv-limit0.2": {"default": {"sr": 0.8, "cr": 0.1}},
        "ours-cv-limit0.8": {"default": {"sr": 0.85, "cr": 0.14}, "sf": {"sr": 0.91, "cr": 0.08}},
    }
    rows = [line for line in sweep_section(policies, summary, ["default", "sf"]).splitlines() if line[:3] == "| 0"]
    assert rows == [
        "| 0.2 | `ours-cv-limit0.2` | — | 4.00 | — | — | 80.00 / 10.00 | — |",
        "| 0.4 | `ours-cv` | 0.90 | 2.80 | 20.18 | 3.30 | 83.50 / 15.00 | 90.00 / 10.00 |",
        "| 0.8 | `ours-cv-limit0.8` | 1.20 | 1.00 | — | — | 85.00 / 14.00 | 91.00 / 8.00 |",
    ]
    assert "not shipped yet" in sweep_section({"ours-cv": policies["ours-cv"]}, summary, ["default"])


def test_cross_section_tabulates_each_policy_both_ways():
    def entry(sr, cr):
        return {"sr": sr, "cr": cr, "std": {"sr": 0.01, "cr": 0.005}}

    summary = {
        "ours-cv": {"default": entry(0.835, 0.15), "visible": entry(0.9776, 0.0088)},
        "ours-cv-visible": {"default": entry(0.7, 0.25), "visible": entry(0.95, 0.03)},
    }
    both = cross_section(summary, ("ours-cv", "ours-cv-visible"), ("default", "visible"))
    assert "| policy | on `default` | on `visible` |" in both
    assert "| `ours-cv` | 83.50 ± 1.00 / 15.00 ± 0.50 | 97.76 ± 1.00 / 0.88 ± 0.50 |" in both
    assert "| `ours-cv-visible` | 70.00 ± 1.00 / 25.00 ± 0.50 | 95.00 ± 1.00 / 3.00 ± 0.50 |" in both
    del summary["ours-cv-visible"]["visible"]
    half = cross_section(summary, ("ours-cv", "ours-cv-visible"), ("default", "visible"))
    assert "`ours-cv-visible` not shipped yet" in half and "| `ours-cv` |" in half
    assert "| `ours-cv-visible` |" not in half


def test_a_resume_may_add_cross_cells_but_not_drop_them():
    cell = ["ours-cv", {"name": "visible"}]
    assert _grows(None, [cell]) and _grows([], []) and _grows([cell], [cell, ["x", {}]])
    assert not _grows([cell], []) and not _grows([cell], [["ours-cv", {"name": "visible", "humans": 5}]])


def test_every_learned_method_is_shipped_and_on_the_paper_page():
    """A policy registered in LEARNED but left out of the suite, or shipped without its weights, config,
    command and log, or shipped but never registered, fails here rather than going missing from the page. An
    averaged policy's log is its last member's, which must be shipped."""
    import torch

    from harness.methods import AVERAGED, LEARNED
    from harness.suite import SUITES
    from rl.policy import POLICY_DIR

    on_page = {m.removesuffix("+fallback") for m in SUITES["paper"].learned}
    assert set(LEARNED) - on_page == set()
    assert on_page - set(LEARNED) == set()
    for name in LEARNED:
        logged = AVERAGED[name][-1] if name in AVERAGED else name
        assert logged in LEARNED, name
        for part in ("policy.pt", "config.json", "COMMAND.md"):
            assert (POLICY_DIR / name / part).is_file(), f"{name}: {part} is not shipped"
        assert (POLICY_DIR / logged / "history.jsonl").is_file(), f"{name}: no training log is shipped"
        if name in AVERAGED:  # the members named in harness.methods are the ones averaged
            payload = torch.load(POLICY_DIR / name / "policy.pt", map_location="cpu", weights_only=False)
            assert payload["averaged_from"] == list(AVERAGED[name]), name
    assert {d.name for d in POLICY_DIR.iterdir() if d.is_dir() and not d.name.startswith("_")} == set(LEARNED)


def test_the_committed_results_page_holds_every_method_of_the_paper_suite():
    """A method added to the suite but never run into the committed page (its resume not yet done) fails here:
    the page and the run archive beside it must hold a row for it in every scenario."""
    from pathlib import Path

    from harness.suite import SUITES, archive_dir

    page = Path(__file__).resolve().parents[1] / "docs" / "results.md"
    suite = SUITES["paper"]
    archived = json.loads((archive_dir(page, suite) / "run.json").read_text())
    methods = [*suite.methods, *suite.learned]
    assert set(methods) - set(archived["methods"]) == set()
    sections = page.read_text().split("## Learned policies")[0].split("\n### ")[1:]
    tables = {section.split("\n", 1)[0]: section for section in sections}
    assert set(tables) == set(suite.scenarios)
    for scenario, table in tables.items():
        missing = [m for m in methods if f"\n| `{m}` |" not in table]
        assert missing == [], f"{scenario}: no row for {missing}"


def test_every_learned_method_of_the_paper_suite_runs_an_episode(tmp_path):
    """Each of the suite's learned methods (its shipped weights, its predictor, its fallback) runs under
    evaluate: the page test runs only a few of them."""
    from harness.suite import SUITES

    learned = list(SUITES["paper"].learned)
    out = tmp_path / "run"
    assert main(["--method", *learned, "--episodes", "1", "--seeds", "0", "--quiet", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(summary) == sorted(learned)
    assert all(summary[m]["default"]["episodes"] == 1 for m in learned)


def test_suite_rejects_methods_and_scenarios_of_its_own(capsys):
    assert main(["--suite", "paper", "--method", "orca"]) == 2
    assert "--suite chooses the methods" in capsys.readouterr().err


PAGE_TEST_LEARNED = ("ours-cv", "ours-gst+fallback", "ours-cv-limit0.8", "ours-cv-visible")
"""The learned methods the page test runs: one of each kind the page treats apart (a sweep point, the cross
pair, GST, a fallback), on 2 seeds. All 22 on 5 seeds took minutes; each shipped policy runs in the test below."""


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_paper_suite_writes_the_results_page(tmp_path, monkeypatch):
    from dataclasses import replace

    from harness.suite import SUITES

    monkeypatch.setitem(SUITES, "paper", replace(SUITES["paper"], learned=PAGE_TEST_LEARNED, seeds=(0, 1)))
    report = tmp_path / "docs" / "results.md"
    argv = ["--suite", "paper", "--episodes", "1", "--out", str(tmp_path / "run"), "--report", str(report), "--quiet"]
    assert main(argv) == 0
    page = report.read_text()
    for heading in ("### default", "### rushing", "### sf", "### groups", "## Conformal coverage", "## Real-time loop"):
        assert heading in page
    for method in ("sf-paper", "orca-paper", "mpc-cost", "orca", "mpc", "orca+fallback"):
        assert f"| `{method}` |" in page
    assert "| `orca-paper` | ORCA | 67.84 / 27.52 |" in page
    assert "| groups | cv |" in page and "| `mpc` |" in page.split("## Real-time loop")[1]
    assert "2 seeds x 1 episodes" in page and "(1 worker)" in page and "episodes ran in" in page
    assert page.count("Generated by `evaluate --suite paper") == 1
    cross = page.split("cross-evaluation")[1].split("## ")[0]  # ours-cv (shipped) is run on `visible` too
    assert "| `ours-cv` | " in cross and "on `default+visible`" in cross
    assert "ours-cv on default+visible" not in page  # a first run adds nothing on resume
    for image in ("results_sr_cr.png", "loop_timing.png"):
        assert (report.parent / "img" / image).stat().st_size > 1000

    def measured_again(*args, **kwargs):
        raise AssertionError("coverage measured again on resume")

    monkeypatch.setattr("harness.coverage.run_coverage", measured_again)
    assert main([*argv, "--resume", "--rerun", "orca"]) == 0  # a resumed suite reuses the coverage measured before
    assert "(over 2 invocations: the run was resumed)" in report.read_text()  # the wall times add up
    assert "`orca` rerun (`--rerun`) at commit" in report.read_text()
    assert main([*argv, "--resume", "--rerun-scenario", "groups"]) == 0
    assert "every method on `groups` rerun (`--rerun-scenario`) at commit" in report.read_text()
    assert "Started by `evaluate --suite paper" in report.read_text()  # the first invocation's command
    assert "(1 worker in the last invocation)" in report.read_text()

    # The run is kept beside the page, sorted: a fresh clone (no run directory) resumes from it.
    archive = report.parent / "data" / "suite-paper"
    assert "`data/suite-paper/` beside this page" in report.read_text()
    records = EpisodeLog.read(tmp_path / "run" / "episodes.jsonl")
    with lzma.open(archive / "episodes.jsonl.xz", "rt") as f:
        archived = [json.loads(line) for line in f]
    assert archived == sorted(records, key=episode_key) and len(archived) == len(records) > 0
    shutil.rmtree(tmp_path / "run")

    def run_nothing(jobs, *args, **kwargs):
        assert not jobs, "an archived episode was run again"

    monkeypatch.setattr("harness.cli.run_jobs", run_nothing)
    assert main([*argv, "--resume"]) == 0
    assert EpisodeLog.read(tmp_path / "run" / "episodes.jsonl") == archived
    assert "(over 4 invocations: the run was resumed)" in report.read_text()


def test_restoring_an_archived_run_refuses_a_directory_that_holds_one(tmp_path):
    from harness.suite import restore_run

    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "episodes.jsonl").write_text("")
    with pytest.raises(FileExistsError, match="already holds a run"):
        restore_run(tmp_path / "archive", tmp_path / "run")

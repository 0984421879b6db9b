"""Evaluation harness: the ``evaluate`` CLI, episode runner, summaries and tables."""

from .methods import METHODS, make_planner
from .results import summarize
from .runner import Job, Outputs, run_job, run_jobs

__all__ = ["METHODS", "Job", "Outputs", "make_planner", "run_job", "run_jobs", "summarize"]

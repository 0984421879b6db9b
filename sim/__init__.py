"""Batched crowd simulator (CrowdNav++ semantics): world, human models, scenarios, gym envs, metrics.

Importing ``sim`` registers the gymnasium environment ``CrowdNav-v0``.
"""

from .config import ConfigError, GroupConfig, HumanConfig, ORCAConfig, RobotConfig, SocialForceConfig, WorldConfig
from .env import CrowdNavEnv, CrowdNavVectorEnv, register_envs
from .metrics import EpisodeMetrics, aggregate, episode_metrics
from .observation import Observation
from .scenario import Scenario, ScenarioError, builtin_scenarios, get_scenario, load_scenario_file
from .trajectory import Trajectory, TrajectoryRecorder
from .world import COLLISION, OUTCOMES, RUNNING, SUCCESS, TIMEOUT, CrowdWorld, StepResult, episode_seed

register_envs()

__all__ = [
    "COLLISION",
    "OUTCOMES",
    "RUNNING",
    "SUCCESS",
    "TIMEOUT",
    "ConfigError",
    "CrowdNavEnv",
    "CrowdNavVectorEnv",
    "CrowdWorld",
    "EpisodeMetrics",
    "GroupConfig",
    "HumanConfig",
    "ORCAConfig",
    "Observation",
    "RobotConfig",
    "Scenario",
    "ScenarioError",
    "SocialForceConfig",
    "StepResult",
    "Trajectory",
    "TrajectoryRecorder",
    "WorldConfig",
    "aggregate",
    "builtin_scenarios",
    "episode_metrics",
    "episode_seed",
    "get_scenario",
    "load_scenario_file",
    "register_envs",
]

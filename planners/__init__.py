"""Planners: the Planner protocol and the robot planners compared by ``evaluate``."""

from .base import BatchedPlanner, EpisodeInfo, Planner
from .orca_planner import ORCAPlanner
from .social_force_planner import SocialForcePlanner

__all__ = ["BatchedPlanner", "EpisodeInfo", "ORCAPlanner", "Planner", "SocialForcePlanner"]

"""The Yahboom ROSMASTER X3: a safe velocity interface, its serial protocol, a person tracker and the
deploy loop that runs any planner from detections to wheels (``deploy``). ``robot.ros2`` wraps the loop in a
ROS 2 node and is the only part that needs rclpy."""

from .loop import DeployConfig, DeployLoop, GoalConfig, Odometry
from .tracker import Tracker, TrackerConfig
from .x3 import BodyCommand, Geometry, ReportDecoder, VelocityInterface, X3Limits, motion_frame

__all__ = [
    "BodyCommand",
    "DeployConfig",
    "DeployLoop",
    "Geometry",
    "GoalConfig",
    "Odometry",
    "ReportDecoder",
    "Tracker",
    "TrackerConfig",
    "VelocityInterface",
    "X3Limits",
    "motion_frame",
]

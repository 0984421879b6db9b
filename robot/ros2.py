"""A ROS 2 node around :class:`~robot.loop.DeployLoop`: detections and odometry in, ``cmd_vel`` out.

    ros2 run ... (or) python -m robot.ros2 --ros-args -p planner:=mpc -p goal_x:=5.0 -p goal_y:=0.0

Subscribes ``detections`` (``geometry_msgs/PoseArray``, people in the odometry frame) and ``odom``
(``nav_msgs/Odometry``); publishes ``cmd_vel`` as ``geometry_msgs/Twist`` (what the Yahboom driver takes)
or ``TwistStamped`` (``use_stamped_cmd_vel``). The planner runs at ``rate_hz``; a faster timer applies the
interface's watchdog, so the base stops within ``watchdog_timeout`` when planning stalls. Parameters mirror
:class:`~robot.loop.DeployConfig` and :class:`~robot.x3.X3Limits`. All logic is in the plain classes the
tests drive; this module only connects them to rclpy, which is imported here and nowhere else.
"""

from __future__ import annotations

import math
import sys

import numpy as np

ROS_HINT = (
    "robot.ros2 needs ROS 2's Python client (rclpy), which does not come from pip: install ROS 2 "
    "(https://docs.ros.org, e.g. Humble or Jazzy) and source its setup.bash, then run this again"
)


def _rclpy():
    try:
        import rclpy
        from geometry_msgs.msg import PoseArray, Twist, TwistStamped
        from nav_msgs.msg import Odometry as OdometryMsg
        from rclpy.node import Node
    except ImportError:
        raise SystemExit(ROS_HINT) from None
    return rclpy, Node, PoseArray, Twist, TwistStamped, OdometryMsg


def main(argv: list[str] | None = None) -> int:
    rclpy, Node, PoseArray, Twist, TwistStamped, OdometryMsg = _rclpy()
    from harness.methods import make_planner

    from .loop import DeployConfig, DeployLoop, GoalConfig, Odometry
    from .x3 import X3Limits

    class PlannerNode(Node):
        def __init__(self):
            super().__init__("crowdnav_planner")
            p = {
                name: self.declare_parameter(name, default).value
                for name, default in (
                    ("planner", "mpc"),
                    ("rate_hz", 6.0),
                    ("v_max", 0.6),
                    ("goal_mode", "fixed"),
                    ("goal_x", 5.0),
                    ("goal_y", 0.0),
                    ("lookahead", 5.0),
                    ("heading", 0.0),
                    ("lateral", 0.0),
                    ("use_stamped_cmd_vel", False),
                    ("vx_limit", 0.6),
                    ("vy_limit", 0.6),
                    ("wz_limit", 2.0),
                    ("watchdog_timeout", 0.5),
                )
            }
            goal = GoalConfig(
                mode=p["goal_mode"],
                goal=(p["goal_x"], p["goal_y"]),
                lookahead=p["lookahead"],
                heading=p["heading"],
                lateral=p["lateral"],
            )
            limits = X3Limits(
                vx=p["vx_limit"], vy=p["vy_limit"], wz=p["wz_limit"], watchdog_timeout=p["watchdog_timeout"]
            )
            self.loop = DeployLoop(
                make_planner(p["planner"], {"mpc": {"realtime": True}}),
                DeployConfig(rate_hz=p["rate_hz"], v_max=p["v_max"], limits=limits, goal=goal),
            )
            self.stamped = bool(p["use_stamped_cmd_vel"])
            self.publisher = self.create_publisher(TwistStamped if self.stamped else Twist, "cmd_vel", 1)
            self.create_subscription(OdometryMsg, "odom", self.on_odom, 10)
            self.create_subscription(PoseArray, "detections", self.on_detections, 10)
            self.odom: Odometry | None = None
            self.detections = np.zeros((0, 2))
            self.create_timer(1.0 / p["rate_hz"], self.on_plan)
            self.create_timer(0.05, self.on_watchdog)

        def now(self) -> float:
            return self.get_clock().now().nanoseconds * 1e-9

        def on_odom(self, msg) -> None:
            q, v = msg.pose.pose.orientation, msg.twist.twist.linear
            yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
            c, s = math.cos(yaw), math.sin(yaw)
            self.odom = Odometry(
                msg.pose.pose.position.x, msg.pose.pose.position.y, yaw, c * v.x - s * v.y, s * v.x + c * v.y
            )

        def on_detections(self, msg) -> None:
            self.detections = np.array([[p.position.x, p.position.y] for p in msg.poses]).reshape(-1, 2)

        def publish(self, command) -> None:
            twist = Twist()
            twist.linear.x, twist.linear.y, twist.angular.z = command.vx, command.vy, command.wz
            if self.stamped:
                stamped = TwistStamped()
                stamped.header.stamp = self.get_clock().now().to_msg()
                stamped.twist = twist
                self.publisher.publish(stamped)
            else:
                self.publisher.publish(twist)

        def on_plan(self) -> None:
            if self.odom is not None:
                command, _ = self.loop.step(self.detections, self.odom, self.now())
                self.publish(command)

        def on_watchdog(self) -> None:
            self.publish(self.loop.tick(self.now()))

    rclpy.init(args=argv)
    node = PlannerNode()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.publish(node.loop.interface.stop())
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

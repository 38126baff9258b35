"""Send an exported arm trajectory to a ROS 2 joint_trajectory_controller.

``dereps export RUN --out DIR`` writes one ``trajectory_msgs/JointTrajectory``
per arm (``DIR/mean_arm0.json``, ...).  This script turns one of them into a
``control_msgs/action/FollowJointTrajectory`` goal and, where ROS 2 (rclpy)
is installed, sends it to ``/<controller>/follow_joint_trajectory`` and waits
for the result.  Without ROS it builds the same goal as a plain dict and
prints it (as JSON) instead, so the conversion can be checked anywhere.

    python examples/ros2_follow_joint_trajectory.py DIR/mean_arm0.json \
        --controller left_joint_trajectory_controller

The grippers run on their own actions (``DIR/mean_gripper.json``:
``franka_msgs/action/Move`` and ``Grasp`` goals with their times); a
dual-arm cell sends one goal per arm controller at the same moment.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def goal_dict(trajectory: dict[str, Any], goal_time_tolerance: float = 0.5) -> dict[str, Any]:
    """A FollowJointTrajectory goal (as a dict) of a JointTrajectory message dict."""
    sec, frac = divmod(float(goal_time_tolerance), 1.0)
    return {
        "trajectory": trajectory,
        "path_tolerance": [],
        "goal_tolerance": [],
        "goal_time_tolerance": {"sec": int(sec), "nanosec": int(round(frac * 1e9))},
    }


def send(goal: dict[str, Any], controller: str) -> int:  # pragma: no cover - needs ROS 2
    """Send ``goal`` with rclpy; returns the action's error code (0: success)."""
    import rclpy
    from builtin_interfaces.msg import Duration
    from control_msgs.action import FollowJointTrajectory
    from rclpy.action import ActionClient
    from trajectory_msgs.msg import JointTrajectoryPoint

    rclpy.init()
    node = rclpy.create_node("dereps_follow_joint_trajectory")
    client = ActionClient(node, FollowJointTrajectory, f"/{controller}/follow_joint_trajectory")
    if not client.wait_for_server(timeout_sec=10.0):
        node.get_logger().error(f"no action server /{controller}/follow_joint_trajectory")
        return 1
    msg = FollowJointTrajectory.Goal()
    traj = goal["trajectory"]
    msg.trajectory.joint_names = list(traj["joint_names"])
    for p in traj["points"]:
        pt = JointTrajectoryPoint()
        pt.positions, pt.velocities = p["positions"], p["velocities"]
        pt.accelerations = p["accelerations"]
        pt.time_from_start = Duration(sec=p["time_from_start"]["sec"],
                                      nanosec=p["time_from_start"]["nanosec"])
        msg.trajectory.points.append(pt)
    tol = goal["goal_time_tolerance"]
    msg.goal_time_tolerance = Duration(sec=tol["sec"], nanosec=tol["nanosec"])
    future = client.send_goal_async(msg)
    rclpy.spin_until_future_complete(node, future)
    handle = future.result()
    if handle is None or not handle.accepted:
        node.get_logger().error("the controller rejected the goal")
        return 1
    result = handle.get_result_async()
    rclpy.spin_until_future_complete(node, result)
    code = int(result.result().result.error_code)
    node.destroy_node()
    rclpy.shutdown()
    return code


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trajectory", type=Path, help="An exported NAME_<arm>.json.")
    ap.add_argument("--controller", default="joint_trajectory_controller",
                    help="The joint_trajectory_controller's name.")
    ap.add_argument("--goal-time-tolerance", type=float, default=0.5, help="s")
    ap.add_argument("--print", dest="dry", action="store_true",
                    help="Print the goal even where ROS 2 is installed.")
    args = ap.parse_args(argv)
    traj = json.loads(args.trajectory.read_text(encoding="utf-8"))
    goal = goal_dict(traj, args.goal_time_tolerance)
    try:
        import rclpy  # noqa: F401
    except ImportError:
        rclpy_found = False
    else:
        rclpy_found = True
    if rclpy_found and not args.dry:  # pragma: no cover - needs ROS 2
        return send(goal, args.controller)
    pts = traj["points"]
    end = pts[-1]["time_from_start"]
    print(f"# ROS 2 not found: the FollowJointTrajectory goal for /{args.controller}/"
          f"follow_joint_trajectory ({len(pts)} points, {end['sec'] + end['nanosec'] * 1e-9:.3f} s)",
          file=sys.stderr)
    json.dump(goal, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())

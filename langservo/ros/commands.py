"""`langservo ros node` and `langservo ros sim` (ROS 1; rospy is imported only when they run).

Everything after the subcommand is passed to ROS: remappings (`image:=/camera/image`), private
parameters (`_control_rate:=30`) and the `__name:=` / `__ns:=` arguments roslaunch adds.
"""

from __future__ import annotations

import argparse
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("ros", help="the ROS 1 node and the simulator as a ROS robot (docs/ros.md)",
                              description="ROS 1 integration: `ros node` servoes a real (or simulated) arm "
                                          "through ROS topics; `ros sim` publishes a suite scene as a ROS robot.")
    sub = p.add_subparsers(dest="ros_command", metavar="WHAT")
    for name, help_text in (("node", "the servo node: camera + joint states in, velocities + gripper calls out"),
                            ("sim", "a suite task's PyBullet scene as a ROS robot (camera, joints, dead-man)")):
        q = sub.add_parser(name, help=help_text, description=help_text + "; parameters in docs/ros.md")
        q.add_argument("ros_args", nargs=argparse.REMAINDER,
                       help="ROS arguments: remappings (a:=b), private parameters (_name:=value)")
        q.set_defaults(func=_run, what=name)
    p.set_defaults(func=lambda _a: (p.print_help(), 2)[1])


def _run(args: argparse.Namespace) -> int:
    try:
        import rospy
    except ImportError:
        print("rospy is not importable: install ROS 1 and make it visible (`make ros-setup`, docs/ros.md)",
              file=sys.stderr)
        return 2
    from langservo.ros.config import NodeConfig, SimRobotConfig, from_params

    rospy.init_node("langservo" if args.what == "node" else "langservo_sim",
                    argv=[sys.argv[0], *args.ros_args], disable_signals=False)
    try:
        cfg = from_params(NodeConfig if args.what == "node" else SimRobotConfig,
                          lambda n, d: rospy.get_param("~" + n, d))
    except (ValueError, TypeError) as exc:
        rospy.logfatal(f"bad parameter: {exc}")
        return 2
    if args.what == "node":
        from langservo.ros.node import main
    else:
        from langservo.ros.sim import main
    try:
        return main(cfg)
    except Exception as exc:  # a set-up failure (model folder, scene) says what and exits non-zero
        rospy.logfatal(f"{type(exc).__name__}: {exc}")
        return 1

"""langservo.ros: the servo system as a ROS 1 node, and the simulator as a ROS robot.

ROS-agnostic parts (no rospy import; a ROS 2 node would reuse them as they are):
- `convert`: sensor_msgs/Image fields <-> numpy arrays (rgb8, bgr8, mono8, 32FC1), JPEG/PNG decoding.
- `safety`: the newest-frame buffer and the command channel that applies the safety rules (limits,
  zero on stale frames, on cancel and on faults) and the dead-man timer the simulator applies.
- `bridge`: a `Robot` and a `TaskEnvironment` fed by message callbacks; the finishing primitives are
  timed tool-frame motions and gripper calls.
- `config`: the node's and the simulated robot's parameters as validated frozen dataclasses.

rospy glue: `node` (`langservo ros node`), `sim` (`langservo ros sim`), `msgs` (message building);
`commands` registers the CLI. See docs/ros.md.
"""

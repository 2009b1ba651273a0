<?xml version="1.0"?>
<!-- Makes langservo/ros findable by roslaunch/rospack (ROS_PACKAGE_PATH=<this folder>); see docs/ros.md. -->
<package format="2">
  <name>langservo</name>
  <version>0.1.0</version>
  <description>Robot manipulation from words: the langservo node and the simulator as a ROS robot.</description>
  <maintainer email="langservo@example.org">langservo</maintainer>
  <license>MIT</license>
  <exec_depend>rospy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
</package>

<!-- The langservo node on a real arm (or, with sim:=true, on the simulated ROS robot).
     roslaunch langservo langservo.launch camera:=/camera/color/image_raw command:=/servo/command
     Set LANGSERVO_PYTHON to the Python that has langservo (e.g. .venv/bin/python); docs/ros.md. -->
<launch>
  <arg name="camera" default="/camera/color/image_raw"/>
  <arg name="depth" default=""/>
  <arg name="camera_info" default="/camera/color/camera_info"/>
  <arg name="joint_states" default="/joint_states"/>
  <arg name="command" default="/servo/command"/>
  <arg name="control_space" default="cartesian"/>
  <arg name="gripper_service" default="/gripper"/>
  <arg name="view_service" default=""/>
  <arg name="perception" default="model"/>
  <arg name="model_dir" default=""/>
  <arg name="max_image_age" default="0.5"/>
  <arg name="sim" default="false"/>

  <node if="$(arg sim)" name="langservo_sim" pkg="langservo" type="langservo_sim" output="screen">
    <param name="task" value="pp01"/>
    <param name="view" value="top"/>
    <param name="image_topic" value="$(arg camera)"/>
    <param name="command_topic" value="$(arg command)"/>
    <param name="gripper_service" value="$(arg gripper_service)"/>
  </node>

  <node name="langservo" pkg="langservo" type="langservo_node" output="screen" required="true">
    <param name="image_topic" value="$(arg camera)"/>
    <param name="depth_topic" value="$(arg depth)"/>
    <param name="camera_info_topic" value="$(arg camera_info)"/>
    <param name="joint_states_topic" value="$(arg joint_states)"/>
    <param name="command_topic" value="$(arg command)"/>
    <param name="control_space" value="$(arg control_space)"/>
    <param name="gripper_service" value="$(arg gripper_service)"/>
    <param name="view_service" value="$(arg view_service)"/>
    <param name="perception" value="$(arg perception)"/>
    <param name="model_dir" value="$(arg model_dir)"/>
    <param name="max_image_age" value="$(arg max_image_age)"/>
    <param name="control_rate" value="50.0"/>
    <param name="max_linear" value="0.1"/>
    <param name="max_angular" value="0.6"/>
  </node>
</launch>

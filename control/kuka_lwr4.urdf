<?xml version="1.0"?>
<!--
  KUKA LWR IV, kinematic model written for vico (not a vendor file).
  Seven revolute joints with axes z, -y, z, y, z, -y, z from the base. Joint origins along z:
  base -> joint 1: 0.11 m, joint 1 -> joint 2 (shoulder): 0.2005 m (base to shoulder 0.3105 m),
  shoulder -> elbow (joint 4): 0.40 m (joint 3 half way), elbow -> wrist (joint 6): 0.39 m
  (joint 5 at 0.20 m), wrist -> flange: 0.078 m (joint 7 rotates the flange).
  Position limits +-170 deg on joints 1, 3, 5, 7 and +-120 deg on joints 2, 4, 6; velocity limits
  110, 110, 128, 128, 204, 184, 184 deg/s. The tool frame (the tip that carries the shown item)
  sits 0.12 m along the flange z axis, the approach axis z_e; vico can move it.
  Masses and inertias are rough cylinder values for viewers and dynamic tools; vico's
  controller is kinematic and does not use them.
-->
<robot name="kuka_lwr4">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.055" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.0078" ixy="0" ixz="0" iyy="0.0078" iyz="0" izz="0.01"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.055" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1" length="0.11"/></geometry>
    </visual>
  </link>

  <joint name="lwr_joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="lwr_link_1"/>
    <origin xyz="0 0 0.11" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="176" velocity="1.9198621771937625"/>
  </joint>
  <link name="lwr_link_1">
    <inertial>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <mass value="2.7"/>
      <inertia ixx="0.0119" ixy="0" ixz="0" iyy="0.0119" iyz="0" izz="0.0054"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <geometry><cylinder radius="0.063" length="0.2"/></geometry>
    </visual>
  </link>

  <joint name="lwr_joint_2" type="revolute">
    <parent link="lwr_link_1"/>
    <child link="lwr_link_2"/>
    <origin xyz="0 0 0.2005" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="176" velocity="1.9198621771937625"/>
  </joint>
  <link name="lwr_link_2">
    <inertial>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <mass value="2.7"/>
      <inertia ixx="0.0119" ixy="0" ixz="0" iyy="0.0119" iyz="0" izz="0.0054"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <geometry><cylinder radius="0.063" length="0.2"/></geometry>
    </visual>
  </link>

  <joint name="lwr_joint_3" type="revolute">
    <parent link="lwr_link_2"/>
    <child link="lwr_link_3"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="100" velocity="2.2340214425527418"/>
  </joint>
  <link name="lwr_link_3">
    <inertial>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <mass value="2.7"/>
      <inertia ixx="0.0119" ixy="0" ixz="0" iyy="0.0119" iyz="0" izz="0.0054"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <geometry><cylinder radius="0.063" length="0.2"/></geometry>
    </visual>
  </link>

  <joint name="lwr_joint_4" type="revolute">
    <parent link="lwr_link_3"/>
    <child link="lwr_link_4"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="100" velocity="2.2340214425527418"/>
  </joint>
  <link name="lwr_link_4">
    <inertial>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <mass value="2.7"/>
      <inertia ixx="0.0119" ixy="0" ixz="0" iyy="0.0119" iyz="0" izz="0.0054"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <geometry><cylinder radius="0.063" length="0.2"/></geometry>
    </visual>
  </link>

  <joint name="lwr_joint_5" type="revolute">
    <parent link="lwr_link_4"/>
    <child link="lwr_link_5"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="100" velocity="3.5604716740684323"/>
  </joint>
  <link name="lwr_link_5">
    <inertial>
      <origin xyz="0 0 0.095" rpy="0 0 0"/>
      <mass value="1.7"/>
      <inertia ixx="0.0068" ixy="0" ixz="0" iyy="0.0068" iyz="0" izz="0.0026"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.095" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.19"/></geometry>
    </visual>
  </link>

  <joint name="lwr_joint_6" type="revolute">
    <parent link="lwr_link_5"/>
    <child link="lwr_link_6"/>
    <origin xyz="0 0 0.19" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="30" velocity="3.2114058236695664"/>
  </joint>
  <link name="lwr_link_6">
    <inertial>
      <origin xyz="0 0 0.039" rpy="0 0 0"/>
      <mass value="1.6"/>
      <inertia ixx="0.0014" ixy="0" ixz="0" iyy="0.0014" iyz="0" izz="0.0024"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.039" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.078"/></geometry>
    </visual>
  </link>

  <joint name="lwr_joint_7" type="revolute">
    <parent link="lwr_link_6"/>
    <child link="lwr_link_7"/>
    <origin xyz="0 0 0.078" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="30" velocity="3.2114058236695664"/>
  </joint>
  <link name="lwr_link_7">
    <inertial>
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0003"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.02"/></geometry>
    </visual>
  </link>

  <joint name="lwr_flange_joint" type="fixed">
    <parent link="lwr_link_7"/>
    <child link="lwr_flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="lwr_flange"/>

  <joint name="lwr_tool_joint" type="fixed">
    <parent link="lwr_flange"/>
    <child link="lwr_tool"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
  </joint>
  <link name="lwr_tool"/>
</robot>

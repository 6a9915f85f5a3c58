<?xml version="1.0"?>
<!-- FANUC LR Mate 200iD/7L, written for this project from the published kinematics:
     joint origins, axes, position and speed limits (see README, "The model").
     The root link "world" is the floor; the arm stands on a 0.87 m pedestal.
     Acceleration and jerk limits and the collision capsules are in lrmate200id7l.toml. -->
<robot name="fanuc_lrmate200id7l">
  <link name="world"/>
  <joint name="pedestal" type="fixed"><parent link="world"/><child link="base_link"/><origin xyz="0 0 0.87" rpy="0 0 0"/></joint>
  <link name="base_link"><inertial><origin xyz="0 0 0.12" rpy="0 0 0"/><mass value="8.0"/><inertia ixx="0.08" ixy="0" ixz="0" iyy="0.08" iyz="0" izz="0.08"/></inertial></link>
  <link name="link_1"><inertial><origin xyz="0.02 0 -0.05" rpy="0 0 0"/><mass value="5.09"/><inertia ixx="0.0509" ixy="0" ixz="0" iyy="0.0509" iyz="0" izz="0.0509"/></inertial></link>
  <link name="link_2"><inertial><origin xyz="0 0 0.22" rpy="0 0 0"/><mass value="5.41"/><inertia ixx="0.0541" ixy="0" ixz="0" iyy="0.0541" iyz="0" izz="0.0541"/></inertial></link>
  <link name="link_3"><inertial><origin xyz="0.03 0 0.02" rpy="0 0 0"/><mass value="10.9"/><inertia ixx="0.109" ixy="0" ixz="0" iyy="0.109" iyz="0" izz="0.109"/></inertial></link>
  <link name="link_4"><inertial><origin xyz="0.21 0 0" rpy="0 0 0"/><mass value="2.07"/><inertia ixx="0.0207" ixy="0" ixz="0" iyy="0.0207" iyz="0" izz="0.0207"/></inertial></link>
  <link name="link_5"><inertial><origin xyz="0.03 0 0" rpy="0 0 0"/><mass value="3.07"/><inertia ixx="0.0307" ixy="0" ixz="0" iyy="0.0307" iyz="0" izz="0.0307"/></inertial></link>
  <link name="link_6"><inertial><origin xyz="0.01 0 0" rpy="0 0 0"/><mass value="0.428"/><inertia ixx="0.00428" ixy="0" ixz="0" iyy="0.00428" iyz="0" izz="0.00428"/></inertial></link>
  <joint name="joint_1" type="revolute"><parent link="base_link"/><child link="link_1"/><origin xyz="0 0 0.33" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-2.967060" upper="2.967060" effort="100" velocity="6.457718"/></joint>
  <joint name="joint_2" type="revolute"><parent link="link_1"/><child link="link_2"/><origin xyz="0.05 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-1.745329" upper="2.530727" effort="100" velocity="5.410521"/></joint>
  <joint name="joint_3" type="revolute"><parent link="link_2"/><child link="link_3"/><origin xyz="0 0 0.44" rpy="0 0 0"/><axis xyz="0 -1 0"/><limit lower="-1.221730" upper="3.717551" effort="100" velocity="7.155850"/></joint>
  <joint name="joint_4" type="revolute"><parent link="link_3"/><child link="link_4"/><origin xyz="0 0 0.035" rpy="0 0 0"/><axis xyz="-1 0 0"/><limit lower="-3.316126" upper="3.316126" effort="100" velocity="9.599311"/></joint>
  <joint name="joint_5" type="revolute"><parent link="link_4"/><child link="link_5"/><origin xyz="0.42 0 0" rpy="0 0 0"/><axis xyz="0 -1 0"/><limit lower="-2.181662" upper="2.181662" effort="100" velocity="9.512044"/></joint>
  <joint name="joint_6" type="revolute"><parent link="link_5"/><child link="link_6"/><origin xyz="0.08 0 0" rpy="0 0 0"/><axis xyz="-1 0 0"/><limit lower="-6.283185" upper="6.283185" effort="100" velocity="17.453293"/></joint>
  <link name="flange"/>
  <joint name="link_6-flange" type="fixed"><parent link="link_6"/><child link="flange"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>
  <link name="tool0"/>
  <joint name="flange-tool0" type="fixed"><parent link="flange"/><child link="tool0"/><origin xyz="0 0 0" rpy="3.141593 -1.570796 0"/></joint>
  <!-- the handed-over tool (a power drill, 0.2 m along the flange axis) -->
  <link name="tool_tip"/>
  <joint name="flange-tool_tip" type="fixed"><parent link="flange"/><child link="tool_tip"/><origin xyz="0.2 0 0" rpy="0 0 0"/></joint>
</robot>

<?xml version="1.0"?>
<!-- Nightcrawler-like 3-DoF pneumatic soft arm (Pneubotics). Its real geometry and masses are
     unpublished: this is a stand-in sized from the Killpack lab's pneumatic arms (Baloo's joint
     masses 4.63/2.03/1.65 kg), made heavier at the links because Nightcrawler carries its valves
     on them (paper Sec. III-B). Joint 1 yaws about z; joints 2 and 3 pitch about y, so gravity
     loads them; at q = 0 the arm is stretched out horizontally along x. -->
<robot name="nightcrawler">
  <link name="base"/>
  <link name="shoulder">
    <inertial>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.015"/>
    </inertial>
  </link>
  <link name="upper_arm">
    <inertial>
      <origin xyz="0.4 0 0" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="0.2283" iyz="0" izz="0.2283"/>
    </inertial>
  </link>
  <link name="forearm">
    <inertial>
      <origin xyz="0.3 0 0" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.015" ixy="0" ixz="0" iyy="0.0825" iyz="0" izz="0.0825"/>
    </inertial>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="shoulder"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5708" upper="1.5708" effort="180" velocity="3.0"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="shoulder"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.2" upper="1.2" effort="120" velocity="3.0"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.8 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="1.5708" effort="60" velocity="3.0"/>
  </joint>
</robot>

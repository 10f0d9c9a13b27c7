<?xml version="1.0"?>
<!-- KUKA LBR iiwa 14 R820, written for stap_drake from public kinematic data.
     Kinematics: joint axes z, y, z, -y, z, y, z (world frame, all joints at zero: the arm
     points straight up and every link frame is parallel to the world frame); base to
     shoulder (joint 2) 0.36 m, shoulder to elbow (joint 4) 0.42 m, elbow to wrist (joint 6)
     0.40 m, wrist to flange 0.126 m. These figures, the position limits (+-170, 120, 170,
     120, 170, 120, 175 deg), the speed limits (85, 85, 100, 75, 130, 135, 135 deg/s), the
     acceleration limits and the link masses agree with the iiwa14 model that ships with
     Drake (RobotLocomotion/drake, manipulation/models/iiwa_description). Inertias are
     solid cylinders of those masses (plausible, not CAD values). Collision and visual
     geometry: one capsule per link along its z axis, sized to the real links.
     Frame "ee" is the flange (media flange mounting face), parallel to the world frame
     at q = 0. -->
<robot name="iiwa14" xmlns:drake="http://drake.mit.edu">
  <link name="iiwa_link_0">
    <inertial><origin xyz="0 0 0.07875"/><mass value="5.0"/><inertia ixx="0.016816" iyy="0.016816" izz="0.01296" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.07875"/><geometry><capsule radius="0.09" length="0.0675"/></geometry><material name="iiwa_link_0_color"><color rgba="0.4 0.4 0.4 1"/></material></visual>
    <collision><origin xyz="0 0 0.07875"/><geometry><capsule radius="0.09" length="0.0675"/></geometry></collision>
  </link>
  <link name="iiwa_link_1">
    <inertial><origin xyz="0 0 0.10125"/><mass value="5.76"/><inertia ixx="0.024867" iyy="0.024867" izz="0.010368" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.10125"/><geometry><capsule radius="0.075" length="0.1275"/></geometry><material name="iiwa_link_1_color"><color rgba="1.0 0.42 0.04 1"/></material></visual>
    <collision><origin xyz="0 0 0.10125"/><geometry><capsule radius="0.075" length="0.1275"/></geometry></collision>
  </link>
  <link name="iiwa_link_2">
    <inertial><origin xyz="0 0 0.10225"/><mass value="6.35"/><inertia ixx="0.027845" iyy="0.027845" izz="0.01143" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.10225"/><geometry><capsule radius="0.075" length="0.1295"/></geometry><material name="iiwa_link_2_color"><color rgba="1.0 0.42 0.04 1"/></material></visual>
    <collision><origin xyz="0 0 0.10225"/><geometry><capsule radius="0.075" length="0.1295"/></geometry></collision>
  </link>
  <link name="iiwa_link_3">
    <inertial><origin xyz="0 0 0.10775"/><mass value="3.5"/><inertia ixx="0.016289" iyy="0.016289" izz="0.005488" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.10775"/><geometry><capsule radius="0.07" length="0.1455"/></geometry><material name="iiwa_link_3_color"><color rgba="0.4 0.4 0.4 1"/></material></visual>
    <collision><origin xyz="0 0 0.10775"/><geometry><capsule radius="0.07" length="0.1455"/></geometry></collision>
  </link>
  <link name="iiwa_link_4">
    <inertial><origin xyz="0 0 0.09225"/><mass value="3.5"/><inertia ixx="0.012672" iyy="0.012672" izz="0.005488" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.09225"/><geometry><capsule radius="0.07" length="0.1145"/></geometry><material name="iiwa_link_4_color"><color rgba="1.0 0.42 0.04 1"/></material></visual>
    <collision><origin xyz="0 0 0.09225"/><geometry><capsule radius="0.07" length="0.1145"/></geometry></collision>
  </link>
  <link name="iiwa_link_5">
    <inertial><origin xyz="0 0 0.10775"/><mass value="3.5"/><inertia ixx="0.015911" iyy="0.015911" izz="0.004732" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.10775"/><geometry><capsule radius="0.065" length="0.1505"/></geometry><material name="iiwa_link_5_color"><color rgba="0.4 0.4 0.4 1"/></material></visual>
    <collision><origin xyz="0 0 0.10775"/><geometry><capsule radius="0.065" length="0.1505"/></geometry></collision>
  </link>
  <link name="iiwa_link_6">
    <inertial><origin xyz="0 0 0.0405"/><mass value="1.8"/><inertia ixx="0.002021" iyy="0.002021" izz="0.0020736" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.0405"/><geometry><capsule radius="0.06" length="0.021"/></geometry><material name="iiwa_link_6_color"><color rgba="1.0 0.42 0.04 1"/></material></visual>
    <collision><origin xyz="0 0 0.0405"/><geometry><capsule radius="0.06" length="0.021"/></geometry></collision>
  </link>
  <link name="iiwa_link_7">
    <inertial><origin xyz="0 0 0.0225"/><mass value="1.2"/><inertia ixx="0.0006825" iyy="0.0006825" izz="0.00096" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.0225"/><geometry><capsule radius="0.05" length="0.01"/></geometry><material name="iiwa_link_7_color"><color rgba="0.4 0.4 0.4 1"/></material></visual>
    <collision><origin xyz="0 0 0.0225"/><geometry><capsule radius="0.05" length="0.01"/></geometry></collision>
  </link>
  <joint name="iiwa_joint_1" type="revolute">
    <parent link="iiwa_link_0"/><child link="iiwa_link_1"/>
    <origin xyz="0 0 0.1575"/><axis xyz="0 0 1"/>
    <limit lower="-2.96705972839" upper="2.96705972839" effort="320" velocity="1.4835298642" drake:acceleration="8.57"/>
  </joint>
  <transmission name="iiwa_trans_1" type="SimpleTransmission">
    <actuator name="iiwa_motor_1"/><joint name="iiwa_joint_1"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <joint name="iiwa_joint_2" type="revolute">
    <parent link="iiwa_link_1"/><child link="iiwa_link_2"/>
    <origin xyz="0 0 0.2025"/><axis xyz="0 1 0"/>
    <limit lower="-2.09439510239" upper="2.09439510239" effort="320" velocity="1.4835298642" drake:acceleration="8.57"/>
  </joint>
  <transmission name="iiwa_trans_2" type="SimpleTransmission">
    <actuator name="iiwa_motor_2"/><joint name="iiwa_joint_2"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <joint name="iiwa_joint_3" type="revolute">
    <parent link="iiwa_link_2"/><child link="iiwa_link_3"/>
    <origin xyz="0 0 0.2045"/><axis xyz="0 0 1"/>
    <limit lower="-2.96705972839" upper="2.96705972839" effort="176" velocity="1.74532925199" drake:acceleration="8.74"/>
  </joint>
  <transmission name="iiwa_trans_3" type="SimpleTransmission">
    <actuator name="iiwa_motor_3"/><joint name="iiwa_joint_3"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <joint name="iiwa_joint_4" type="revolute">
    <parent link="iiwa_link_3"/><child link="iiwa_link_4"/>
    <origin xyz="0 0 0.2155"/><axis xyz="0 -1 0"/>
    <limit lower="-2.09439510239" upper="2.09439510239" effort="176" velocity="1.308996939" drake:acceleration="11.36"/>
  </joint>
  <transmission name="iiwa_trans_4" type="SimpleTransmission">
    <actuator name="iiwa_motor_4"/><joint name="iiwa_joint_4"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <joint name="iiwa_joint_5" type="revolute">
    <parent link="iiwa_link_4"/><child link="iiwa_link_5"/>
    <origin xyz="0 0 0.1845"/><axis xyz="0 0 1"/>
    <limit lower="-2.96705972839" upper="2.96705972839" effort="110" velocity="2.26892802759" drake:acceleration="12.23"/>
  </joint>
  <transmission name="iiwa_trans_5" type="SimpleTransmission">
    <actuator name="iiwa_motor_5"/><joint name="iiwa_joint_5"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <joint name="iiwa_joint_6" type="revolute">
    <parent link="iiwa_link_5"/><child link="iiwa_link_6"/>
    <origin xyz="0 0 0.2155"/><axis xyz="0 1 0"/>
    <limit lower="-2.09439510239" upper="2.09439510239" effort="40" velocity="2.35619449019" drake:acceleration="15.72"/>
  </joint>
  <transmission name="iiwa_trans_6" type="SimpleTransmission">
    <actuator name="iiwa_motor_6"/><joint name="iiwa_joint_6"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <joint name="iiwa_joint_7" type="revolute">
    <parent link="iiwa_link_6"/><child link="iiwa_link_7"/>
    <origin xyz="0 0 0.081"/><axis xyz="0 0 1"/>
    <limit lower="-3.05432619099" upper="3.05432619099" effort="40" velocity="2.35619449019" drake:acceleration="15.72"/>
  </joint>
  <transmission name="iiwa_trans_7" type="SimpleTransmission">
    <actuator name="iiwa_motor_7"/><joint name="iiwa_joint_7"/><mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <link name="ee"/>
  <joint name="iiwa_joint_ee" type="fixed">
    <parent link="iiwa_link_7"/><child link="ee"/><origin xyz="0 0 0.045"/>
  </joint>
</robot>

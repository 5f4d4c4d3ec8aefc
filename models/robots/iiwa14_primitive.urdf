<?xml version="1.0"?>
<!-- manip_system primitive-geometry iiwa14: the fallback when Drake's drake_models package is
     unavailable. Kinematics, inertias, limits and transmissions follow the published parameters
     of Drake's iiwa14_primitive_collision.urdf (see shared facts); geometry is cylinders and
     spheres only (visual = collision). Link, joint and frame names are Drake's. -->
<robot xmlns:drake="http://drake.mit.edu" name="iiwa14">
  <material name="Orange"><color rgba="1.0 0.4235 0.0392 1.0"/></material>
  <material name="Grey"><color rgba="0.4 0.4 0.4 1.0"/></material>
  <link name="base"/>
  <joint name="iiwa_base_joint" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="base"/>
    <child link="iiwa_link_0"/>
  </joint>
  <link name="iiwa_link_0">
    <inertial>
      <origin xyz="-0.1 0.0 0.07" rpy="0 0 0"/>
      <mass value="5.0"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="0.03"/>
    </inertial>
    <visual>
      <origin xyz="-0.015 0.0 0.07" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.139" length="0.17"/></geometry>
      <material name="Grey"/>
    </visual>
    <collision>
      <origin xyz="-0.015 0.0 0.07" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.139" length="0.17"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_1" type="revolute">
    <parent link="iiwa_link_0"/>
    <child link="iiwa_link_1"/>
    <origin xyz="0.0 0.0 0.1575" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.96705972839" upper="2.96705972839" velocity="1.4835298641951802" effort="320" drake:acceleration="8.57"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_1">
    <inertial>
      <origin xyz="0.0 -0.03 0.12" rpy="0 0 0"/>
      <mass value="5.76"/>
      <inertia ixx="0.033" ixy="0" ixz="0" iyy="0.0333" iyz="0" izz="0.0123"/>
    </inertial>
    <visual>
      <origin xyz="0.0 -0.014 0.14" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.101" length="0.29"/></geometry>
      <material name="Orange"/>
    </visual>
    <collision>
      <origin xyz="0.0 -0.014 0.14" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.101" length="0.29"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_2" type="revolute">
    <parent link="iiwa_link_1"/>
    <child link="iiwa_link_2"/>
    <origin xyz="0.0 0.0 0.2025" rpy="1.5707963267948966 0.0 3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.09439510239" upper="2.09439510239" velocity="1.4835298641951802" effort="320" drake:acceleration="8.57"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_2">
    <inertial>
      <origin xyz="0.0003 0.059 0.042" rpy="0 0 0"/>
      <mass value="6.35"/>
      <inertia ixx="0.0305" ixy="0" ixz="0" iyy="0.011" iyz="0" izz="0.0304"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.056 0.035" rpy="1.5707963267948966 0.0 0.0"/>
      <geometry><cylinder radius="0.101" length="0.29"/></geometry>
      <material name="Orange"/>
    </visual>
    <collision>
      <origin xyz="0.0 0.056 0.035" rpy="1.5707963267948966 0.0 0.0"/>
      <geometry><cylinder radius="0.101" length="0.29"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_3" type="revolute">
    <parent link="iiwa_link_2"/>
    <child link="iiwa_link_3"/>
    <origin xyz="0.0 0.2045 0.0" rpy="1.5707963267948966 0.0 3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.96705972839" upper="2.96705972839" velocity="1.7453292519943295" effort="176" drake:acceleration="8.74"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_3">
    <inertial>
      <origin xyz="0.0 0.03 0.13" rpy="0 0 0"/>
      <mass value="3.5"/>
      <inertia ixx="0.025" ixy="0" ixz="0" iyy="0.0238" iyz="0" izz="0.0076"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.025 0.137" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.092" length="0.29"/></geometry>
      <material name="Orange"/>
    </visual>
    <collision>
      <origin xyz="0.0 0.025 0.137" rpy="0.0 0.0 0.0"/>
      <geometry><cylinder radius="0.092" length="0.29"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_4" type="revolute">
    <parent link="iiwa_link_3"/>
    <child link="iiwa_link_4"/>
    <origin xyz="0.0 0.0 0.2155" rpy="1.5707963267948966 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.09439510239" upper="2.09439510239" velocity="1.3089969389957472" effort="176" drake:acceleration="11.36"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_4">
    <inertial>
      <origin xyz="0.0 0.067 0.034" rpy="0 0 0"/>
      <mass value="3.5"/>
      <inertia ixx="0.017" ixy="0" ixz="0" iyy="0.006" iyz="0" izz="0.0164"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.056 0.025" rpy="1.5707963267948966 0.0 0.0"/>
      <geometry><cylinder radius="0.092" length="0.25"/></geometry>
      <material name="Orange"/>
    </visual>
    <collision>
      <origin xyz="0.0 0.056 0.025" rpy="1.5707963267948966 0.0 0.0"/>
      <geometry><cylinder radius="0.092" length="0.25"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_5" type="revolute">
    <parent link="iiwa_link_4"/>
    <child link="iiwa_link_5"/>
    <origin xyz="0.0 0.1845 0.0" rpy="-1.5707963267948966 3.141592653589793 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.96705972839" upper="2.96705972839" velocity="2.2689280275926285" effort="110" drake:acceleration="12.23"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_5">
    <inertial>
      <origin xyz="0.0001 0.021 0.076" rpy="0 0 0"/>
      <mass value="3.5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.0087" iyz="0" izz="0.00449"/>
    </inertial>
    <visual>
      <origin xyz="0.0 0.03 0.13" rpy="-0.3 0.0 0.0"/>
      <geometry><cylinder radius="0.07" length="0.29"/></geometry>
      <material name="Orange"/>
    </visual>
    <collision>
      <origin xyz="0.0 0.03 0.13" rpy="-0.3 0.0 0.0"/>
      <geometry><cylinder radius="0.07" length="0.29"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_6" type="revolute">
    <parent link="iiwa_link_5"/>
    <child link="iiwa_link_6"/>
    <origin xyz="0.0 0.0 0.2155" rpy="1.5707963267948966 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.09439510239" upper="2.09439510239" velocity="2.356194490192345" effort="40" drake:acceleration="15.72"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_6">
    <inertial>
      <origin xyz="0.0 0.0006 0.0004" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.0049" ixy="0" ixz="0" iyy="0.0047" iyz="0" izz="0.0036"/>
    </inertial>
    <visual>
      <origin xyz="0.0 -0.016 0.0075" rpy="0.0 0.0 0.0"/>
      <geometry><sphere radius="0.0634"/></geometry>
      <material name="Orange"/>
    </visual>
    <collision>
      <origin xyz="0.0 -0.016 0.0075" rpy="0.0 0.0 0.0"/>
      <geometry><sphere radius="0.0634"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_7" type="revolute">
    <parent link="iiwa_link_6"/>
    <child link="iiwa_link_7"/>
    <origin xyz="0.0 0.081 0.0" rpy="-1.5707963267948966 3.141592653589793 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05432619099" upper="3.05432619099" velocity="2.356194490192345" effort="40" drake:acceleration="15.72"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_7">
    <inertial>
      <origin xyz="0.0 0.0 0.02" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="0.0 -0.0013 -0.0016" rpy="0.0 0.0 0.0"/>
      <geometry><sphere radius="0.0529"/></geometry>
      <material name="Grey"/>
    </visual>
    <collision>
      <origin xyz="0.0 -0.0013 -0.0016" rpy="0.0 0.0 0.0"/>
      <geometry><sphere radius="0.0529"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_ee" type="fixed">
    <parent link="iiwa_link_7"/>
    <child link="iiwa_link_ee_kuka"/>
    <origin xyz="0 0 0.045" rpy="3.141592653589793 3.141592653589793 3.141592653589793"/>
  </joint>
  <link name="iiwa_link_ee_kuka"/>
  <joint name="tool0_joint" type="fixed">
    <parent link="iiwa_link_7"/>
    <child link="iiwa_link_ee"/>
    <origin xyz="0 0 0.045" rpy="0.0 -1.5707963267948966 0.0"/>
  </joint>
  <link name="iiwa_link_ee"/>
  <frame name="iiwa_frame_ee" link="iiwa_link_ee" xyz="0.09 0 0" rpy="3.141592653589793 0.0 1.5707963267948966"/>
  <!-- Without this filter link 5 touches link 7 and joints 6-7 stall at their torque limit. -->
  <drake:collision_filter_group name="iiwa_wrist">
    <drake:member link="iiwa_link_5"/>
    <drake:member link="iiwa_link_6"/>
    <drake:member link="iiwa_link_7"/>
    <drake:ignored_collision_filter_group name="iiwa_wrist"/>
  </drake:collision_filter_group>
  <transmission name="iiwa_tran_1">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="iiwa_joint_1"><hardwareInterface>PositionJointInterface</hardwareInterface></joint>
    <actuator name="iiwa_motor_1">
      <hardwareInterface>PositionJointInterface</hardwareInterface>
      <mechanicalReduction>1</mechanicalReduction>
      <drake:gear_ratio value="160.0"/>
      <drake:rotor_inertia value="0.0001321"/>
    </actuator>
  </transmission>
  <transmission name="iiwa_tran_2">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="iiwa_joint_2"><hardwareInterface>PositionJointInterface</hardwareInterface></joint>
    <actuator name="iiwa_motor_2">
      <hardwareInterface>PositionJointInterface</hardwareInterface>
      <mechanicalReduction>1</mechanicalReduction>
      <drake:gear_ratio value="160.0"/>
      <drake:rotor_inertia value="0.0001321"/>
    </actuator>
  </transmission>
  <transmission name="iiwa_tran_3">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="iiwa_joint_3"><hardwareInterface>PositionJointInterface</hardwareInterface></joint>
    <actuator name="iiwa_motor_3">
      <hardwareInterface>PositionJointInterface</hardwareInterface>
      <mechanicalReduction>1</mechanicalReduction>
      <drake:gear_ratio value="160.0"/>
      <drake:rotor_inertia value="0.0001321"/>
    </actuator>
  </transmission>
  <transmission name="iiwa_tran_4">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="iiwa_joint_4"><hardwareInterface>PositionJointInterface</hardwareInterface></joint>
    <actuator name="iiwa_motor_4">
      <hardwareInterface>PositionJointInterface</hardwareInterface>
      <mechanicalReduction>1</mechanicalReduction>
      <drake:gear_ratio value="160.0"/>
      <drake:rotor_inertia value="0.0001321"/>
    </actuator>
  </transmission>
  <transmission name="iiwa_tran_5">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="iiwa_joint_5"><hardwareInterface>PositionJointInterface</hardwareInterface></joint>
    <actuator name="iiwa_motor_5">
      <hardwareInterface>PositionJointInterface</hardwareInterface>
      <mechanicalReduction>1</mechanicalReduction>
      <drake:gear_ratio value="100.0"/>
      <drake:rotor_inertia value="0.0001321"/>
    </actuator>
  </transmission>
  <transmission name="iiwa_tran_6">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="iiwa_joint_6"><hardwareInterface>PositionJointInterface</hardwareInterface></joint>
    <actuator name="iiwa_motor_6">
      <hardwareInterface>PositionJointInterface</hardwareInterface>
      <mechanicalReduction>1</mechanicalReduction>
      <drake:gear_ratio value="160.0"/>
      <drake:rotor_inertia value="4.54e-05"/>
    </actuator>
  </transmission>
  <transmission name="iiwa_tran_7">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="iiwa_joint_7"><hardwareInterface>PositionJointInterface</hardwareInterface></joint>
    <actuator name="iiwa_motor_7">
      <hardwareInterface>PositionJointInterface</hardwareInterface>
      <mechanicalReduction>1</mechanicalReduction>
      <drake:gear_ratio value="160.0"/>
      <drake:rotor_inertia value="4.54e-05"/>
    </actuator>
  </transmission>
</robot>

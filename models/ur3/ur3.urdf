<?xml version="1.0"?>
<!--
  UR3 (CB3) arm, standard Denavit-Hartenberg parameters (theta, a, d, alpha):
    j1 (0,  0,        0.1519,   pi/2)
    j2 (0, -0.24365,  0,        0)
    j3 (0, -0.21325,  0,        0)
    j4 (0,  0,        0.11235,  pi/2)
    j5 (0,  0,        0.08535, -pi/2)
    j6 (0,  0,        0.0819,   0)
  T_{i-1,i} = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i).

  Frame convention: base_link is DH frame 0. Link i's frame is DH frame i-1
  rotated by q_i about its z axis (joint i's axis), so joint i+1's origin in
  link i is Tz(d_i) Tx(a_i) Rx(alpha_i), and each link's inertia, given in
  DH frame i, is placed with that same transform (inertial origin xyz =
  (a_i, 0, d_i) + Rx(alpha_i) p_com_i, rpy = (alpha_i, 0, 0)). The frame
  tool0 is DH frame 6. Forward kinematics base_link -> tool0 is the plain DH
  product for every q, and q = 0 is the DH zero configuration.

  Masses and centres of mass are the published CB3 values; inertias are
  those of solid cylinders the size of each link. Geometry is primitive
  cylinders (no meshes). Self-collisions between the arm's links are
  filtered (group ur3_arm); the collision shapes are for the environment.
-->
<robot name="ur3" xmlns:drake="http://drake.mit.edu">
  <material name="ur_grey"><color rgba="0.7 0.7 0.7 1"/></material>
  <material name="ur_blue"><color rgba="0.35 0.55 0.8 1"/></material>

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.003398" ixy="0" ixz="0" iyy="0.003398" iyz="0"
               izz="0.004096"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><cylinder radius="0.064" length="0.09"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.045" rpy="0 0 0"/>
      <geometry><cylinder radius="0.064" length="0.09"/></geometry>
    </collision>
  </link>

  <!-- Link 1: frame = DH0 rotated by q1. COM (0, -0.02, 0) in DH1. -->
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0 0.1319" rpy="1.5707963267948966 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.00555" ixy="0" ixz="0" iyy="0.0036" iyz="0"
               izz="0.00555"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1509" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.1509" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
    </collision>
  </link>

  <!-- Link 2: frame = DH1 rotated by q2. COM (0.13, 0, 0.1157) in DH2. -->
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="-0.11365 0 0.1157" rpy="0 0 0"/>
      <mass value="3.42"/>
      <inertia ixx="0.003463" ixy="0" ixz="0" iyy="0.02408" iyz="0"
               izz="0.02408"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.09"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <visual>
      <origin xyz="-0.1218 0 0.12" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.2"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <visual>
      <origin xyz="-0.24365 0 0.115" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.08"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.09"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.1218 0 0.12" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.2"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.24365 0 0.115" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.08"/></geometry>
    </collision>
  </link>

  <!-- Link 3: frame = DH2 rotated by q3. COM (0.05, 0, 0.0238) in DH3. -->
  <link name="forearm_link">
    <inertial>
      <origin xyz="-0.16325 0 0.0238" rpy="0 0 0"/>
      <mass value="1.26"/>
      <inertia ixx="0.0009097" ixy="0" ixz="0" iyy="0.007017" iyz="0"
               izz="0.007017"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.035" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.07"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <visual>
      <origin xyz="-0.1066 0 0.0273" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.035" length="0.17"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <visual>
      <origin xyz="-0.21325 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.06"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.035" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.07"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.1066 0 0.0273" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.035" length="0.17"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.21325 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.06"/></geometry>
    </collision>
  </link>

  <!-- Link 4: frame = DH3 rotated by q4. COM (0, 0, 0.01) in DH4. -->
  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0 -0.01 0.11235" rpy="1.5707963267948966 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.000785" ixy="0" ixz="0" iyy="0.00049" iyz="0"
               izz="0.000785"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.06"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.06"/></geometry>
    </collision>
  </link>

  <!-- Link 5: frame = DH4 rotated by q5. COM (0, 0, 0.01) in DH5. -->
  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0 0.01 0.08535" rpy="-1.5707963267948966 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.000785" ixy="0" ixz="0" iyy="0.00049" iyz="0"
               izz="0.000785"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.08"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.08"/></geometry>
    </collision>
  </link>

  <!-- Link 6: frame = DH5 rotated by q6. COM (0, 0, -0.02) in DH6. -->
  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0 0.0619" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="0.0001363" ixy="0" ixz="0" iyy="0.0001363" iyz="0"
               izz="0.0001792"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.043"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.043"/></geometry>
    </collision>
  </link>

  <!-- Joint i+1's origin in link i: Tz(d_i) Tx(a_i) Rx(alpha_i). -->
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586"
           effort="56" velocity="3.141592653589793"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0.1519" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586"
           effort="56" velocity="3.141592653589793"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.24365 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586"
           effort="28" velocity="3.141592653589793"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.21325 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586"
           effort="12" velocity="6.283185307179586"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0 0.11235" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586"
           effort="12" velocity="6.283185307179586"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.08535" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586"
           effort="12" velocity="6.283185307179586"/>
    <dynamics damping="0.1"/>
  </joint>

  <!-- tool0 = DH frame 6 (the tool flange). -->
  <frame name="tool0" link="wrist_3_link" xyz="0 0 0.0819" rpy="0 0 0"/>

  <transmission type="SimpleTransmission" name="shoulder_pan_trans">
    <actuator name="shoulder_pan_motor"/>
    <joint name="shoulder_pan_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="shoulder_lift_trans">
    <actuator name="shoulder_lift_motor"/>
    <joint name="shoulder_lift_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="elbow_trans">
    <actuator name="elbow_motor"/>
    <joint name="elbow_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="wrist_1_trans">
    <actuator name="wrist_1_motor"/>
    <joint name="wrist_1_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="wrist_2_trans">
    <actuator name="wrist_2_motor"/>
    <joint name="wrist_2_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="wrist_3_trans">
    <actuator name="wrist_3_motor"/>
    <joint name="wrist_3_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>

  <!-- A position-controlled arm: self-collision avoidance is the
       controller's job, not the contact solver's. -->
  <drake:collision_filter_group name="ur3_arm">
    <drake:member link="base_link"/>
    <drake:member link="shoulder_link"/>
    <drake:member link="upper_arm_link"/>
    <drake:member link="forearm_link"/>
    <drake:member link="wrist_1_link"/>
    <drake:member link="wrist_2_link"/>
    <drake:member link="wrist_3_link"/>
    <drake:ignored_collision_filter_group name="ur3_arm"/>
  </drake:collision_filter_group>
</robot>

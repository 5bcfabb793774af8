<?xml version="1.0"?>
<!-- hwcpipe model of the Unitree H1 (19 DoF), written from the published figures:
     joint origins, axes, limits, efforts and velocities, link masses and centres of mass as
     tabulated for unitree_ros h1.urdf (total 59.338 kg). Inertias are those of solid
     primitives of each link's size carrying its mass; collision geometry is primitives only
     (capsules for limbs, boxes for pelvis, torso and feet), no meshes. -->
<robot name="h1">
  <link name="pelvis">
    <inertial>
      <origin xyz="-0.0004 3.7e-05 -0.046864" rpy="0 0 0"/>
      <mass value="5.983"/>
      <inertia ixx="0.0434765" ixy="0" ixz="0" iyy="0.0195445" iyz="0" izz="0.0434765"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.04" rpy="0 0 0"/>
      <geometry><box size="0.14 0.26 0.12"/></geometry>
    </collision>
  </link>
  <link name="left_hip_yaw_link">
    <inertial>
      <origin xyz="-0.061433 1.7e-05 0.007627" rpy="0 0 0"/>
      <mass value="2.965"/>
      <inertia ixx="0.00370625" ixy="0" ixz="0" iyy="0.00432396" iyz="0" izz="0.00432396"/>
    </inertial>
  </link>
  <link name="left_hip_roll_link">
    <inertial>
      <origin xyz="-0.005276 -0.013573 4e-06" rpy="0 0 0"/>
      <mass value="2.715"/>
      <inertia ixx="0.00314488" ixy="0" ixz="0" iyy="0.00339375" iyz="0" izz="0.00314488"/>
    </inertial>
  </link>
  <link name="left_hip_pitch_link">
    <inertial>
      <origin xyz="0.007636 -0.029298 -0.08267" rpy="0 0 0"/>
      <mass value="4.953"/>
      <inertia ixx="0.0704977" ixy="0" ixz="0" iyy="0.0704977" iyz="0" izz="0.0089154"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.2" rpy="0 0 0"/>
      <geometry><capsule radius="0.05" length="0.25"/></geometry>
    </collision>
  </link>
  <link name="left_knee_link">
    <inertial>
      <origin xyz="0.003406 -0.005279 -0.143702" rpy="0 0 0"/>
      <mass value="2.824"/>
      <inertia ixx="0.039083" ixy="0" ixz="0" iyy="0.039083" iyz="0" izz="0.0028593"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.2" rpy="0 0 0"/>
      <geometry><capsule radius="0.04" length="0.26"/></geometry>
    </collision>
  </link>
  <link name="left_ankle_link">
    <inertial>
      <origin xyz="0.042537 0 -0.041674" rpy="0 0 0"/>
      <mass value="0.725"/>
      <inertia ixx="0.000271875" ixy="0" ixz="0" iyy="0.00479104" iyz="0" izz="0.00495417"/>
    </inertial>
    <collision>
      <origin xyz="0.05 0 -0.047" rpy="0 0 0"/>
      <geometry><box size="0.28 0.06 0.03"/></geometry>
    </collision>
  </link>
  <link name="right_hip_yaw_link">
    <inertial>
      <origin xyz="-0.061433 -1.7e-05 0.007627" rpy="0 0 0"/>
      <mass value="2.965"/>
      <inertia ixx="0.00370625" ixy="0" ixz="0" iyy="0.00432396" iyz="0" izz="0.00432396"/>
    </inertial>
  </link>
  <link name="right_hip_roll_link">
    <inertial>
      <origin xyz="-0.005276 0.013573 4e-06" rpy="0 0 0"/>
      <mass value="2.715"/>
      <inertia ixx="0.00314488" ixy="0" ixz="0" iyy="0.00339375" iyz="0" izz="0.00314488"/>
    </inertial>
  </link>
  <link name="right_hip_pitch_link">
    <inertial>
      <origin xyz="0.007636 0.029298 -0.08267" rpy="0 0 0"/>
      <mass value="4.953"/>
      <inertia ixx="0.0704977" ixy="0" ixz="0" iyy="0.0704977" iyz="0" izz="0.0089154"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.2" rpy="0 0 0"/>
      <geometry><capsule radius="0.05" length="0.25"/></geometry>
    </collision>
  </link>
  <link name="right_knee_link">
    <inertial>
      <origin xyz="0.003406 0.005279 -0.143702" rpy="0 0 0"/>
      <mass value="2.824"/>
      <inertia ixx="0.039083" ixy="0" ixz="0" iyy="0.039083" iyz="0" izz="0.0028593"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.2" rpy="0 0 0"/>
      <geometry><capsule radius="0.04" length="0.26"/></geometry>
    </collision>
  </link>
  <link name="right_ankle_link">
    <inertial>
      <origin xyz="0.042537 0 -0.041674" rpy="0 0 0"/>
      <mass value="0.725"/>
      <inertia ixx="0.000271875" ixy="0" ixz="0" iyy="0.00479104" iyz="0" izz="0.00495417"/>
    </inertial>
    <collision>
      <origin xyz="0.05 0 -0.047" rpy="0 0 0"/>
      <geometry><box size="0.28 0.06 0.03"/></geometry>
    </collision>
  </link>
  <link name="torso_link">
    <inertial>
      <origin xyz="0.000489 0.002797 0.20484" rpy="0 0 0"/>
      <mass value="17.789"/>
      <inertia ixx="0.522404" ixy="0" ixz="0" iyy="0.429901" iyz="0" izz="0.211096"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.25" rpy="0 0 0"/>
      <geometry><box size="0.16 0.30 0.42"/></geometry>
    </collision>
  </link>
  <link name="left_shoulder_pitch_link">
    <inertial>
      <origin xyz="0.005045 0.053657 -0.015715" rpy="0 0 0"/>
      <mass value="1.142"/>
      <inertia ixx="0.00106587" ixy="0" ixz="0" iyy="0.0009136" iyz="0" izz="0.00106587"/>
    </inertial>
  </link>
  <link name="left_shoulder_roll_link">
    <inertial>
      <origin xyz="0.000679 0.00115 -0.094076" rpy="0 0 0"/>
      <mass value="0.852"/>
      <inertia ixx="0.0013632" ixy="0" ixz="0" iyy="0.0013632" iyz="0" izz="0.0006816"/>
    </inertial>
  </link>
  <link name="left_shoulder_yaw_link">
    <inertial>
      <origin xyz="0.01365 0.002767 -0.16266" rpy="0 0 0"/>
      <mass value="0.862"/>
      <inertia ixx="0.00321813" ixy="0" ixz="0" iyy="0.00321813" iyz="0" izz="0.0006896"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <geometry><capsule radius="0.035" length="0.14"/></geometry>
    </collision>
  </link>
  <link name="left_elbow_link">
    <inertial>
      <origin xyz="0.164862 0.000118 -0.015734" rpy="0 0 0"/>
      <mass value="0.745"/>
      <inertia ixx="0.00033525" ixy="0" ixz="0" iyy="0.00575512" iyz="0" izz="0.00575512"/>
    </inertial>
    <collision>
      <origin xyz="0.15 0 -0.01" rpy="0 1.57079633 0"/>
      <geometry><capsule radius="0.03" length="0.24"/></geometry>
    </collision>
  </link>
  <link name="right_shoulder_pitch_link">
    <inertial>
      <origin xyz="0.005045 -0.053657 -0.015715" rpy="0 0 0"/>
      <mass value="1.142"/>
      <inertia ixx="0.00106587" ixy="0" ixz="0" iyy="0.0009136" iyz="0" izz="0.00106587"/>
    </inertial>
  </link>
  <link name="right_shoulder_roll_link">
    <inertial>
      <origin xyz="0.000679 -0.00115 -0.094076" rpy="0 0 0"/>
      <mass value="0.852"/>
      <inertia ixx="0.0013632" ixy="0" ixz="0" iyy="0.0013632" iyz="0" izz="0.0006816"/>
    </inertial>
  </link>
  <link name="right_shoulder_yaw_link">
    <inertial>
      <origin xyz="0.01365 -0.002767 -0.16266" rpy="0 0 0"/>
      <mass value="0.862"/>
      <inertia ixx="0.00321813" ixy="0" ixz="0" iyy="0.00321813" iyz="0" izz="0.0006896"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <geometry><capsule radius="0.035" length="0.14"/></geometry>
    </collision>
  </link>
  <link name="right_elbow_link">
    <inertial>
      <origin xyz="0.164862 -0.000118 -0.015734" rpy="0 0 0"/>
      <mass value="0.745"/>
      <inertia ixx="0.00033525" ixy="0" ixz="0" iyy="0.00575512" iyz="0" izz="0.00575512"/>
    </inertial>
    <collision>
      <origin xyz="0.15 0 -0.01" rpy="0 1.57079633 0"/>
      <geometry><capsule radius="0.03" length="0.24"/></geometry>
    </collision>
  </link>
  <link name="imu_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <joint name="left_hip_yaw_joint" type="revolute">
    <origin xyz="0 0.0875 -0.1742" rpy="0 0 0"/>
    <parent link="pelvis"/>
    <child link="left_hip_yaw_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.43" upper="0.43" effort="200" velocity="23"/>
  </joint>
  <joint name="left_hip_roll_joint" type="revolute">
    <origin xyz="0.039468 0 0" rpy="0 0 0"/>
    <parent link="left_hip_yaw_link"/>
    <child link="left_hip_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.43" upper="0.43" effort="200" velocity="23"/>
  </joint>
  <joint name="left_hip_pitch_joint" type="revolute">
    <origin xyz="0 0.11536 0" rpy="0 0 0"/>
    <parent link="left_hip_roll_link"/>
    <child link="left_hip_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14" upper="2.53" effort="200" velocity="23"/>
  </joint>
  <joint name="left_knee_joint" type="revolute">
    <origin xyz="0 0 -0.4" rpy="0 0 0"/>
    <parent link="left_hip_pitch_link"/>
    <child link="left_knee_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.26" upper="2.05" effort="300" velocity="14"/>
  </joint>
  <joint name="left_ankle_joint" type="revolute">
    <origin xyz="0 0 -0.4" rpy="0 0 0"/>
    <parent link="left_knee_link"/>
    <child link="left_ankle_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.87" upper="0.52" effort="40" velocity="9"/>
  </joint>
  <joint name="right_hip_yaw_joint" type="revolute">
    <origin xyz="0 -0.0875 -0.1742" rpy="0 0 0"/>
    <parent link="pelvis"/>
    <child link="right_hip_yaw_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.43" upper="0.43" effort="200" velocity="23"/>
  </joint>
  <joint name="right_hip_roll_joint" type="revolute">
    <origin xyz="0.039468 0 0" rpy="0 0 0"/>
    <parent link="right_hip_yaw_link"/>
    <child link="right_hip_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.43" upper="0.43" effort="200" velocity="23"/>
  </joint>
  <joint name="right_hip_pitch_joint" type="revolute">
    <origin xyz="0 -0.11536 0" rpy="0 0 0"/>
    <parent link="right_hip_roll_link"/>
    <child link="right_hip_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14" upper="2.53" effort="200" velocity="23"/>
  </joint>
  <joint name="right_knee_joint" type="revolute">
    <origin xyz="0 0 -0.4" rpy="0 0 0"/>
    <parent link="right_hip_pitch_link"/>
    <child link="right_knee_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.26" upper="2.05" effort="300" velocity="14"/>
  </joint>
  <joint name="right_ankle_joint" type="revolute">
    <origin xyz="0 0 -0.4" rpy="0 0 0"/>
    <parent link="right_knee_link"/>
    <child link="right_ankle_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.87" upper="0.52" effort="40" velocity="9"/>
  </joint>
  <joint name="torso_joint" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="pelvis"/>
    <child link="torso_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.35" upper="2.35" effort="200" velocity="23"/>
  </joint>
  <joint name="left_shoulder_pitch_joint" type="revolute">
    <origin xyz="0.0055 0.15535 0.42999" rpy="0.43633 0 0"/>
    <parent link="torso_link"/>
    <child link="left_shoulder_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.87" upper="2.87" effort="40" velocity="9"/>
  </joint>
  <joint name="left_shoulder_roll_joint" type="revolute">
    <origin xyz="-0.0055 0.0565 -0.0165" rpy="-0.43633 0 0"/>
    <parent link="left_shoulder_pitch_link"/>
    <child link="left_shoulder_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.34" upper="3.11" effort="40" velocity="9"/>
  </joint>
  <joint name="left_shoulder_yaw_joint" type="revolute">
    <origin xyz="0 0 -0.1343" rpy="0 0 0"/>
    <parent link="left_shoulder_roll_link"/>
    <child link="left_shoulder_yaw_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.3" upper="4.45" effort="18" velocity="20"/>
  </joint>
  <joint name="left_elbow_joint" type="revolute">
    <origin xyz="0.0185 0 -0.198" rpy="0 0 0"/>
    <parent link="left_shoulder_yaw_link"/>
    <child link="left_elbow_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.25" upper="2.61" effort="18" velocity="20"/>
  </joint>
  <joint name="right_shoulder_pitch_joint" type="revolute">
    <origin xyz="0.0055 -0.15535 0.42999" rpy="-0.43633 0 0"/>
    <parent link="torso_link"/>
    <child link="right_shoulder_pitch_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.87" upper="2.87" effort="40" velocity="9"/>
  </joint>
  <joint name="right_shoulder_roll_joint" type="revolute">
    <origin xyz="-0.0055 -0.0565 -0.0165" rpy="0.43633 0 0"/>
    <parent link="right_shoulder_pitch_link"/>
    <child link="right_shoulder_roll_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.11" upper="0.34" effort="40" velocity="9"/>
  </joint>
  <joint name="right_shoulder_yaw_joint" type="revolute">
    <origin xyz="0 0 -0.1343" rpy="0 0 0"/>
    <parent link="right_shoulder_roll_link"/>
    <child link="right_shoulder_yaw_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.45" upper="1.3" effort="18" velocity="20"/>
  </joint>
  <joint name="right_elbow_joint" type="revolute">
    <origin xyz="0.0185 0 -0.198" rpy="0 0 0"/>
    <parent link="right_shoulder_yaw_link"/>
    <child link="right_elbow_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.25" upper="2.61" effort="18" velocity="20"/>
  </joint>
  <joint name="imu_joint" type="fixed">
    <origin xyz="-0.04452 -0.01891 0.27756" rpy="0 0 0"/>
    <parent link="torso_link"/>
    <child link="imu_link"/>
  </joint>
</robot>

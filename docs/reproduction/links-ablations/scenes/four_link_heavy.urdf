<?xml version='1.0' encoding='ASCII'?>
<robot name="four_link_heavy">
  <link name="base">
    <visual name="base">
      <geometry>
        <cylinder radius="0.06" length="0.06"/>
      </geometry>
      <material name="grey">
        <color rgba="0.5 0.5 0.5 1.0"/>
      </material>
    </visual>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0.15 0.0 0.0" rpy="0.0 -0.0 0.0"/>
      <mass value="3.0"/>
      <inertia ixx="0.00135" ixy="0.0" ixz="0.0" iyy="0.023174999999999998" iyz="0.0" izz="0.023174999999999998"/>
    </inertial>
    <visual name="link1">
      <geometry>
        <cylinder radius="0.03" length="0.3"/>
      </geometry>
      <origin xyz="0.15 0.0 0.0" rpy="-0.0 1.5707963267948966 0.0"/>
      <material name="orange">
        <color rgba="1.0 0.5 0.0 1.0"/>
      </material>
    </visual>
    <collision name="link1">
      <geometry>
        <cylinder radius="0.03" length="0.3"/>
      </geometry>
      <origin xyz="0.15 0.0 0.0" rpy="-0.0 1.5707963267948966 0.0"/>
    </collision>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0.125 0.0 0.0" rpy="0.0 -0.0 0.0"/>
      <mass value="3.0"/>
      <inertia ixx="0.00135" ixy="0.0" ixz="0.0" iyy="0.0163" iyz="0.0" izz="0.0163"/>
    </inertial>
    <visual name="link2">
      <geometry>
        <cylinder radius="0.03" length="0.25"/>
      </geometry>
      <origin xyz="0.125 0.0 0.0" rpy="-0.0 1.5707963267948966 0.0"/>
      <material name="orange">
        <color rgba="1.0 0.5 0.0 1.0"/>
      </material>
    </visual>
    <collision name="link2">
      <geometry>
        <cylinder radius="0.03" length="0.25"/>
      </geometry>
      <origin xyz="0.125 0.0 0.0" rpy="-0.0 1.5707963267948966 0.0"/>
    </collision>
  </link>
  <link name="link3">
    <inertial>
      <origin xyz="0.125 0.0 0.0" rpy="0.0 -0.0 0.0"/>
      <mass value="3.6"/>
      <inertia ixx="0.00162" ixy="0.0" ixz="0.0" iyy="0.019559999999999998" iyz="0.0" izz="0.019559999999999998"/>
    </inertial>
    <visual name="link3">
      <geometry>
        <cylinder radius="0.03" length="0.25"/>
      </geometry>
      <origin xyz="0.125 0.0 0.0" rpy="-0.0 1.5707963267948966 0.0"/>
      <material name="orange">
        <color rgba="1.0 0.5 0.0 1.0"/>
      </material>
    </visual>
    <collision name="link3">
      <geometry>
        <cylinder radius="0.03" length="0.25"/>
      </geometry>
      <origin xyz="0.125 0.0 0.0" rpy="-0.0 1.5707963267948966 0.0"/>
    </collision>
  </link>
  <link name="link4">
    <inertial>
      <origin xyz="0.1 0.0 0.0" rpy="0.0 -0.0 0.0"/>
      <mass value="6.0"/>
      <inertia ixx="0.0027" ixy="0.0" ixz="0.0" iyy="0.021350000000000004" iyz="0.0" izz="0.021350000000000004"/>
    </inertial>
    <visual name="link4">
      <geometry>
        <cylinder radius="0.03" length="0.2"/>
      </geometry>
      <origin xyz="0.1 0.0 0.0" rpy="-0.0 1.5707963267948966 0.0"/>
      <material name="orange">
        <color rgba="1.0 0.5 0.0 1.0"/>
      </material>
    </visual>
    <collision name="link4">
      <geometry>
        <cylinder radius="0.03" length="0.2"/>
      </geometry>
      <origin xyz="0.1 0.0 0.0" rpy="-0.0 1.5707963267948966 0.0"/>
    </collision>
  </link>
  <link name="tip"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="100.0" velocity="50.0" lower="-2.8" upper="2.8"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.3 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="100.0" velocity="50.0" lower="-2.6" upper="2.6"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.25 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="100.0" velocity="50.0" lower="-2.6" upper="2.6"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0.25 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="100.0" velocity="50.0" lower="-2.6" upper="2.6"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="link4"/>
    <child link="tip"/>
    <origin xyz="0.2 0.0 0.0" rpy="0.0 -0.0 0.0"/>
  </joint>
  <material name="grey">
    <color rgba="0.5 0.5 0.5 1.0"/>
  </material>
  <material name="orange">
    <color rgba="1.0 0.5 0.0 1.0"/>
  </material>
</robot>

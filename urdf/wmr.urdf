<?xml version="1.0"?>
<!--
  The simulated differential-drive robot of config/paper_circle.yaml (a Pioneer 3-DX):
  sim_plant's defaults wheel_radius 0.0975 m and wheel_separation 0.33 m, its
  left_wheel_joint / right_wheel_joint names in joint_states, its base_frame_id base_link
  (the axle centre, the point whose pose odom reports; odom -> base_link comes from odom,
  not from this file), the model's mass 1.5 kg and yaw inertia 0.03 kg m^2. Both wheel
  joints turn about +y: a positive angle rolls the robot forward. A passive caster at the
  rear carries the chassis. robot_state_publisher (sim.launch.py robot_description:=true)
  publishes it; test/test_cli.py checks it against sim_plant's parameters. The physics
  engine's robot (runtime/engine.py) has its geometry, masses and inertias
  (test/test_engine_plant.py checks them).
-->
<robot name="wmr">
  <link name="base_link">
    <visual>
      <origin xyz="-0.05 0 0.06" rpy="0 0 0"/>
      <geometry>
        <box size="0.42 0.26 0.18"/>
      </geometry>
    </visual>
    <collision>
      <origin xyz="-0.05 0 0.06" rpy="0 0 0"/>
      <geometry>
        <box size="0.42 0.26 0.18"/>
      </geometry>
    </collision>
    <inertial>
      <!-- The centre of mass behind the axle, towards the caster: the chassis rests on it. -->
      <origin xyz="-0.05 0 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.0125" ixy="0" ixz="0" iyy="0.0261" iyz="0" izz="0.03"/>
    </inertial>
  </link>

  <link name="left_wheel">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry>
        <cylinder radius="0.0975" length="0.047"/>
      </geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry>
        <cylinder radius="0.0975" length="0.047"/>
      </geometry>
    </collision>
    <inertial>
      <mass value="0.1"/>
      <inertia ixx="0.00026" ixy="0" ixz="0" iyy="0.00048" iyz="0" izz="0.00026"/>
    </inertial>
  </link>

  <link name="right_wheel">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry>
        <cylinder radius="0.0975" length="0.047"/>
      </geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry>
        <cylinder radius="0.0975" length="0.047"/>
      </geometry>
    </collision>
    <inertial>
      <mass value="0.1"/>
      <inertia ixx="0.00026" ixy="0" ixz="0" iyy="0.00048" iyz="0" izz="0.00026"/>
    </inertial>
  </link>

  <!-- Wheel centres on the axle, half the wheel separation (0.33 m / 2) either side. -->
  <joint name="left_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="left_wheel"/>
    <origin xyz="0 0.165 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <joint name="right_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="right_wheel"/>
    <origin xyz="0 -0.165 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>

  <link name="caster">
    <visual>
      <geometry>
        <sphere radius="0.0375"/>
      </geometry>
    </visual>
    <collision>
      <geometry>
        <sphere radius="0.0375"/>
      </geometry>
    </collision>
    <inertial>
      <mass value="0.05"/>
      <inertia ixx="0.00003" ixy="0" ixz="0" iyy="0.00003" iyz="0" izz="0.00003"/>
    </inertial>
  </link>

  <!-- On the ground like the wheels: its centre one caster radius above it. -->
  <joint name="caster_joint" type="fixed">
    <parent link="base_link"/>
    <child link="caster"/>
    <origin xyz="-0.2 0 -0.06" rpy="0 0 0"/>
  </joint>
</robot>

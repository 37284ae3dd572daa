<?xml version="1.0"?>
<!--
  SAMSUNG FARA-AT2, 3-DOF (waist, shoulder, elbow), from Vo et al., Mathematics 2025,
  13(16), 2641, section 4.1. This file is the single source of truth for the arm: the
  PyBullet plant loads it, and fara_gym.model.RobotModel parses the same numbers.

  Kinematic assumptions (the paper gives only lengths, masses, CoMs and inertias):
  - Zero pose: the arm stands straight up. Gravity is -z in the world (= base) frame.
  - joint1 (waist) turns link1 about the vertical base z axis, located at the base origin.
  - joint2 (shoulder) sits l1 = 0.15 m above joint1 on link1's z axis and turns link2
    about link1's y axis (horizontal).
  - joint3 (elbow) sits l2 = 0.255 m along link2's z axis and turns link3 about link2's
    y axis (parallel to joint2).
  - l3 = 0.41 m is the length of link3: the tool point sits at (0, 0, l3) in link3's frame
    (shown as a sphere on link3). It only matters for Cartesian plots.
  - Each link frame coincides with the frame of the joint that drives it, so the paper's
    CoM offsets "relative to each link's coordinate frame" are the <inertial> origins.
  - The extraction lost every minus sign. The CoMs here are the reading "identified" of
    fara_gym.plants (docs/plant_identification.md): as printed except link 3's z, read as
    -80.5 mm (below the elbow axis, on the side away from the tool). Other readings (e.g.
    "as_printed", every coordinate positive) are loaded by rewriting these <inertial>
    blocks (fara_gym.sim), so this file holds one reading and the registry all of them.
  - The inertia diagonals are taken about each CoM, axes parallel to the link frame
    (no products of inertia: the paper gives none).
  - Joints are "continuous" with no <limit>: position limits would add constraint forces
    and a URDF velocity limit becomes a hard velocity cap in PyBullet; neither belongs in
    the paper's torque-level model. No <dynamics> damping: friction is the paper's
    f_r = 0.01 sign(qd) + 2 qd, applied by the environment.
  - Visual geometry is simple cylinders/boxes and carries no mass; there are no collision
    shapes (the arm never touches anything), which is why the loader must pass
    URDF_USE_INERTIA_FROM_FILE.
-->
<robot name="fara_at2">
  <material name="grey"><color rgba="0.55 0.57 0.6 1"/></material>
  <material name="blue"><color rgba="0.15 0.35 0.75 1"/></material>
  <material name="orange"><color rgba="0.95 0.55 0.1 1"/></material>

  <link name="base">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.1"/>
      <geometry><cylinder radius="0.12" length="0.2"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <link name="link1">
    <inertial>
      <origin xyz="0.0983 0.0029 0.0854"/>
      <mass value="56.5"/>
      <inertia ixx="0.39" ixy="0" ixz="0" iyy="0.59" iyz="0" izz="0.56"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.075"/>
      <geometry><cylinder radius="0.1" length="0.15"/></geometry>
      <material name="blue"/>
    </visual>
  </link>

  <link name="link2">
    <inertial>
      <origin xyz="0.0055 0.000001 0.1569"/>
      <mass value="35.6"/>
      <inertia ixx="0.76" ixy="0" ixz="0" iyy="0.44" iyz="0" izz="0.39"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1275"/>
      <geometry><box size="0.08 0.08 0.255"/></geometry>
      <material name="orange"/>
    </visual>
  </link>

  <link name="link3">
    <inertial>
      <origin xyz="0.0546 0.00001 -0.0805"/>
      <mass value="58.9"/>
      <inertia ixx="0.22" ixy="0" ixz="0" iyy="1.2" iyz="0" izz="1.2"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.205"/>
      <geometry><box size="0.06 0.06 0.41"/></geometry>
      <material name="blue"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.41"/>
      <geometry><sphere radius="0.03"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <joint name="joint1" type="continuous">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>

  <joint name="joint2" type="continuous">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.15"/>
    <axis xyz="0 1 0"/>
  </joint>

  <joint name="joint3" type="continuous">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 0.255"/>
    <axis xyz="0 1 0"/>
  </joint>

</robot>

<?xml version="1.0"?>
<!-- Yaskawa Motoman HP20D with an eye-in-hand camera, written for servoplan from the HP20D's data sheet.
     Frames follow the ROS-Industrial Motoman convention (x forward, z up, joint frames parallel to base_link at
     zero). Collision geometry = the facts sheet's section-4 primitives; capsules are written as a cylinder plus
     two spheres because URDF has no capsule tag (Pinocchio drops <capsule>). Velocity limits are the MH24 proxy
     values of the facts sheet (unverified for the HP20D). -->
<robot name="motoman_hp20d">
  <material name="yaskawa_blue"><color rgba="0.12 0.30 0.72 1"/></material>
  <material name="grey"><color rgba="0.55 0.57 0.60 1"/></material>
  <material name="black"><color rgba="0.08 0.08 0.08 1"/></material>

  <link name="base_link">
    <visual><origin xyz="-0.075 0 0.105"/><geometry><box size="0.55 0.40 0.21"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="-0.075 0 0.105"/><geometry><box size="0.55 0.40 0.21"/></geometry></collision>
  </link>
  <link name="link_1_s">
    <visual><origin xyz="0.02 -0.01 -0.10"/><geometry><box size="0.52 0.48 0.50"/></geometry><material name="yaskawa_blue"/></visual>
    <collision><origin xyz="0.02 -0.01 -0.10"/><geometry><box size="0.52 0.48 0.50"/></geometry></collision>
  </link>
  <link name="link_2_l">
    <visual><origin xyz="0 -0.16 0.38"/><geometry><cylinder radius="0.12" length="0.76"/></geometry><material name="yaskawa_blue"/></visual>
    <visual><origin xyz="0 -0.16 0"/><geometry><sphere radius="0.12"/></geometry><material name="yaskawa_blue"/></visual>
    <visual><origin xyz="0 -0.16 0.76"/><geometry><sphere radius="0.12"/></geometry><material name="yaskawa_blue"/></visual>
    <collision><origin xyz="0 -0.16 0.38"/><geometry><cylinder radius="0.12" length="0.76"/></geometry></collision>
    <collision><origin xyz="0 -0.16 0"/><geometry><sphere radius="0.12"/></geometry></collision>
    <collision><origin xyz="0 -0.16 0.76"/><geometry><sphere radius="0.12"/></geometry></collision>
  </link>
  <link name="link_3_u">
    <visual><origin xyz="0.09 -0.045 0.04"/><geometry><box size="0.41 0.37 0.36"/></geometry><material name="yaskawa_blue"/></visual>
    <collision><origin xyz="0.09 -0.045 0.04"/><geometry><box size="0.41 0.37 0.36"/></geometry></collision>
  </link>
  <link name="link_4_r">
    <visual><origin xyz="0.415 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.10" length="0.33"/></geometry><material name="yaskawa_blue"/></visual>
    <visual><origin xyz="0.25 0 0"/><geometry><sphere radius="0.10"/></geometry><material name="yaskawa_blue"/></visual>
    <visual><origin xyz="0.58 0 0"/><geometry><sphere radius="0.10"/></geometry><material name="yaskawa_blue"/></visual>
    <collision><origin xyz="0.415 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.10" length="0.33"/></geometry></collision>
    <collision><origin xyz="0.25 0 0"/><geometry><sphere radius="0.10"/></geometry></collision>
    <collision><origin xyz="0.58 0 0"/><geometry><sphere radius="0.10"/></geometry></collision>
  </link>
  <link name="link_5_b">
    <visual><origin xyz="0.02 0 0"/><geometry><box size="0.15 0.14 0.13"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0.02 0 0"/><geometry><box size="0.15 0.14 0.13"/></geometry></collision>
  </link>
  <link name="link_6_t">
    <visual><origin xyz="-0.015 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.05" length="0.03"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="-0.015 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.05" length="0.03"/></geometry></collision>
  </link>
  <link name="tool0"/>
  <!-- camera body on the flange: 0.08 m along the tool axis, lens face at 0.10 m -->
  <link name="camera_link">
    <visual><origin xyz="0 0 0.05"/><geometry><box size="0.07 0.07 0.10"/></geometry><material name="black"/></visual>
    <collision><origin xyz="0 0 0.05"/><geometry><box size="0.07 0.07 0.10"/></geometry></collision>
  </link>
  <!-- optical frame: z forward (along tool0 z), x right (tool0 y), y down (tool0 -x) -->
  <link name="camera_optical"/>
  <link name="base"/>

  <joint name="joint_1_s" type="revolute">
    <parent link="base_link"/><child link="link_1_s"/>
    <origin xyz="0 0 0.505" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="1000" velocity="3.438298"/>
  </joint>
  <joint name="joint_2_l" type="revolute">
    <parent link="link_1_s"/><child link="link_2_l"/>
    <origin xyz="0.150 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.919862177193762" upper="2.705260340591211" effort="1000" velocity="3.316126"/>
  </joint>
  <joint name="joint_3_u" type="revolute">
    <parent link="link_2_l"/><child link="link_3_u"/>
    <origin xyz="0 0 0.760" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-1.4835298641951802" upper="2.792526803190927" effort="1000" velocity="3.665191"/>
  </joint>
  <joint name="joint_4_r" type="revolute">
    <parent link="link_3_u"/><child link="link_4_r"/>
    <origin xyz="0 0 0.140" rpy="0 0 0"/><axis xyz="-1 0 0"/>
    <limit lower="-3.490658503988659" upper="3.490658503988659" effort="500" velocity="7.155850"/>
  </joint>
  <joint name="joint_5_b" type="revolute">
    <parent link="link_4_r"/><child link="link_5_b"/>
    <origin xyz="0.795 0 0" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-2.443460952792061" upper="2.443460952792061" effort="500" velocity="7.155850"/>
  </joint>
  <joint name="joint_6_t" type="revolute">
    <parent link="link_5_b"/><child link="link_6_t"/>
    <origin xyz="0.105 0 0" rpy="0 0 0"/><axis xyz="-1 0 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="300" velocity="10.821041"/>
  </joint>
  <joint name="joint_6_t-tool0" type="fixed">
    <parent link="link_6_t"/><child link="tool0"/>
    <origin xyz="0 0 0" rpy="3.141592653589793 -1.5707963267948966 0"/>
  </joint>
  <joint name="tool0-camera_link" type="fixed">
    <parent link="tool0"/><child link="camera_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="camera_link-camera_optical" type="fixed">
    <parent link="camera_link"/><child link="camera_optical"/>
    <origin xyz="0 0 0.10" rpy="0 0 1.5707963267948966"/>
  </joint>
  <joint name="base_link-base" type="fixed">
    <parent link="base_link"/><child link="base"/>
    <origin xyz="0 0 0.505" rpy="0 0 0"/>
  </joint>
</robot>

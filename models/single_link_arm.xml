<!--
  Single-link robot arm of Wei, Liu, Zong, Shen (J. Franklin Inst. 2019), Example 2, eq. (51):
      J_i x1'' = -D x1' - m_i g L sin(x1) + sat(u) + d0 + f(x)
  Hinge `shoulder` about the horizontal y axis; x1 = 0 hangs straight down, positive x1 and
  positive motor torque both turn about +y, gravity restores (-m g L sin x1).
  As shipped, this file IS mode 1 of eq. (52) (models/single_link_arm.toml): J_1 = 15 kg m^2
  about the axis (link/rotor 14.9795 + payload sphere 0.4 m r^2 = 0.0005 + m L^2 = 0.02),
  m_1 = 0.5 kg at L = 0.2 m, D = 1 N m s/rad, rho = 2 N m, g = 9.8 m/s^2, dt = 0.0005 s, so
  `python -m mujoco.viewer --mjcf models/single_link_arm.xml` simulates the paper's plant
  (tests/test_plant.py checks qM and qfrc_bias / sin q on this raw file). The plant
  (arm_testbed/plant/mujoco_arm.py) sets the same quantities per mode from the mode table and
  the scenario at load time. See models/README.md.
-->
<mujoco model="single_link_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0005" gravity="0 0 -9.8" integrator="Euler">
    <flag contact="disable"/>
  </option>

  <visual>
    <global azimuth="90" elevation="-10"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".2 .3 .4" rgb2=".1 .2 .3" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="4 4" reflectance="0.1"/>
    <material name="link" rgba="0.75 0.75 0.8 1"/>
    <material name="payload" rgba="0.85 0.35 0.2 1"/>
    <material name="base" rgba="0.3 0.3 0.35 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="0 -1.5 1.5" dir="0 1 -1"/>
    <geom name="floor" type="plane" size="1 1 0.01" pos="0 0 -0.45" material="grid"/>
    <!-- the motor housing; its axis is the joint axis (y) -->
    <geom name="base" type="cylinder" size="0.035 0.03" pos="0 0.04 0" euler="1.5707963267948966 0 0" material="base"/>

    <body name="link" pos="0 0 0">
      <joint name="shoulder" type="hinge" axis="0 1 0" damping="1"/>
      <!-- Rotor + link: centre of mass on the axis, so it adds inertia but no gravity torque.
           Its inertia is set per mode so that the total about the axis equals J_i. -->
      <inertial pos="0 0 0" mass="0.001" diaginertia="14.9795 14.9795 14.9795"/>
      <geom name="link" type="capsule" fromto="0 0 0 0 0 -0.2" size="0.012" mass="0" material="link"/>
      <body name="payload" pos="0 0 -0.2">
        <!-- point-like payload of mass m_i at L = 0.2 m from the axis -->
        <inertial pos="0 0 0" mass="0.5" diaginertia="0.0005 0.0005 0.0005"/>
        <geom name="payload" type="sphere" size="0.05" mass="0" material="payload"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- saturation sat(u) happens here: ctrl and force are clamped to ±ρ -->
    <motor name="shoulder_motor" joint="shoulder" gear="1" ctrlrange="-2 2" forcerange="-2 2"/>
  </actuator>

  <sensor>
    <!-- what the controller measures (through arm_testbed/plant/sensing.py), never qpos/qvel -->
    <jointpos name="shoulder_angle" joint="shoulder"/>
    <jointvel name="shoulder_rate" joint="shoulder"/>
  </sensor>
</mujoco>

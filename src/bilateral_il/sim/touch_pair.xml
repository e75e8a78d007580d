<!--
  One bilateral-il environment: a master and a slave 3-DOF Touch-like haptic device
  (base yaw, shoulder pitch, elbow pitch; links of 0.133 m), a pen on the slave,
  a desk and a sheet of paper whose top height is set at run time (mocap body).

  Frames: each device's desk frame has its origin on the desk below the yaw axis, z up.
  The slave's desk frame is this file's world frame; the master stands 0.5 m along +y.
  Joint signs: j1 about +z (yaw), j2 and j3 about -y, so a positive pitch raises the arm.

  Only the pen tip and the paper collide (contype/conaffinity); everything else is visual,
  so replicated environments (sim/world.py) never touch each other.
  Open it with:  python -m mujoco.viewer --mjcf=src/bilateral_il/sim/touch_pair.xml
-->
<mujoco model="touch_pair">
  <compiler angle="radian" autolimits="true"/>
  <!-- elliptic friction cone: the pyramidal one couples the pen's sliding velocity into its
       normal force and makes it chatter (docs/simulation.md) -->
  <option timestep="0.0005" integrator="Euler" cone="elliptic" gravity="0 0 -9.81"/>

  <default>
    <geom contype="0" conaffinity="0" rgba="0.75 0.75 0.78 1"/>
    <joint type="hinge" damping="0.0015" armature="0.0005" limited="false"/>
    <motor ctrllimited="true" ctrlrange="-0.5 0.5" gear="1"/>
    <default class="link">
      <geom type="capsule" size="0.006" rgba="0.85 0.85 0.9 1"/>
    </default>
  </default>

  <visual>
    <global offwidth="1280" offheight="960"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.45 0.35" rgb2="0.5 0.4 0.3" width="128" height="128"/>
    <material name="desk" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light pos="0.1 0.25 1.0" dir="0 0 -1"/>
    <geom name="desk" type="box" pos="0.15 0.25 -0.01" size="0.35 0.5 0.01" material="desk"/>

    <!-- an A4 sheet (210 x 297 mm) on a stack; its top is at the paper height (mocap z).
         Pen-paper contact: a stack of paper that gives under the pen and stiffens as it is
         pressed (impedance 0.5 at the surface, 0.95 from 0.2 mm in): 0.13-0.15 mm at about 1 N -->
    <body name="paper" mocap="true" pos="0.16 0 0.045">
      <geom name="paper" type="box" pos="0 0 -0.005" size="0.105 0.1485 0.005" rgba="0.97 0.97 0.95 1"
            contype="1" conaffinity="1" friction="0.15 0.005 0.0001" solref="0.02 1" solimp="0.5 0.95 0.0002"/>
      <site name="mark_a" pos="-0.0071 0.0473 0.0001" size="0.002" rgba="1 0 0 1"/>
      <site name="mark_b" pos="-0.0071 -0.0473 0.0001" size="0.002" rgba="0 0 1 1"/>
    </body>

    <!-- slave device, holding the pen -->
    <body name="slave_base" pos="0 0 0">
      <geom type="cylinder" pos="0 0 0.03" size="0.05 0.03" rgba="0.2 0.2 0.25 1"/>
      <body name="slave_turret" pos="0 0 0.12">
        <joint name="slave_j1" axis="0 0 1"/>
        <geom type="cylinder" fromto="0 0 -0.06 0 0 0" size="0.02" mass="0.08"/>
        <body name="slave_upper">
          <joint name="slave_j2" axis="0 -1 0"/>
          <geom class="link" fromto="0 0 0 0.133 0 0" mass="0.04"/>
          <body name="slave_fore" pos="0.133 0 0">
            <joint name="slave_j3" axis="0 -1 0"/>
            <geom class="link" fromto="0 0 0 0.133 0 0" mass="0.035"/>
            <geom name="slave_pen_tip" type="sphere" pos="0.133 0 0" size="0.001" mass="0.001"
                  contype="1" conaffinity="1" rgba="0.1 0.1 0.6 1" friction="0.15 0.005 0.0001"
                  solref="0.02 1" solimp="0.5 0.95 0.0002"/>
            <site name="slave_tip" pos="0.133 0 0" size="0.0015"/>
          </body>
        </body>
      </body>
    </body>

    <!-- master device; the operator's hand holds the stylus tip -->
    <body name="master_base" pos="0 0.5 0">
      <geom type="cylinder" pos="0 0 0.03" size="0.05 0.03" rgba="0.25 0.2 0.2 1"/>
      <body name="master_turret" pos="0 0 0.12">
        <joint name="master_j1" axis="0 0 1"/>
        <geom type="cylinder" fromto="0 0 -0.06 0 0 0" size="0.02" mass="0.08"/>
        <body name="master_upper">
          <joint name="master_j2" axis="0 -1 0"/>
          <geom class="link" fromto="0 0 0 0.133 0 0" mass="0.04"/>
          <body name="master_fore" pos="0.133 0 0">
            <joint name="master_j3" axis="0 -1 0"/>
            <geom class="link" fromto="0 0 0 0.133 0 0" mass="0.035"/>
            <geom type="sphere" pos="0.133 0 0" size="0.001" mass="0.001" rgba="0.6 0.1 0.1 1"/>
            <site name="master_tip" pos="0.133 0 0" size="0.0015"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="master_m1" joint="master_j1"/>
    <motor name="master_m2" joint="master_j2"/>
    <motor name="master_m3" joint="master_j3"/>
    <motor name="slave_m1" joint="slave_j1"/>
    <motor name="slave_m2" joint="slave_j2"/>
    <motor name="slave_m3" joint="slave_j3"/>
  </actuator>
</mujoco>

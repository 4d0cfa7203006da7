<mujoco model="peg_transfer">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10" noslip_iterations="3"/>
  <visual><global offwidth="640" offheight="480"/><quality shadowsize="0"/></visual>
  <default>
    <geom solref="0.004 1" solimp="0.99 0.998 0.0002" friction="1.2 0.01 0.001" condim="4"/>
    <site group="4"/>
  </default>
  <asset>
    <material name="table" rgba="0.55 0.55 0.58 1"/>
    <material name="board" rgba="0.12 0.36 0.2 1"/>
    <material name="peg" rgba="0.7 0.7 0.66 1"/>
    <material name="ring" rgba="1.0 0.85 0.2 1"/>
    <material name="shaft" rgba="0.2 0.2 0.22 1"/>
    <material name="metal" rgba="0.04 0.04 0.05 1"/>
    <material name="clevis" rgba="0.95 0.95 0.97 1"/>
  </asset>
  <worldbody>
    <light name="top" directional="true" pos="0 0 0.5" dir="0 0 -1"/>
    <camera name="endoscope" pos="0.011 -0.04 0.2" xyaxes="1 0 -0 0 0.980581 0.196116" fovy="45"/>
    <geom name="table" type="box" size="0.2 0.16 0.002" pos="0 0 -0.002" material="table" contype="1" conaffinity="2"/>
    <geom name="board" type="box" size="0.038 0.03 0.0025" pos="0 0 0.0025" material="board" contype="1" conaffinity="2"/>
    <geom name="peg_0" type="cylinder" size="0.002 0.0125" pos="-0.018 0.012 0.0175" material="peg" contype="1" conaffinity="2"/>
    <geom name="peg_1" type="cylinder" size="0.002 0.0125" pos="0.018 0.012 0.0175" material="peg" contype="1" conaffinity="2"/>
    <geom name="peg_2" type="cylinder" size="0.002 0.0125" pos="0 -0.016 0.0175" material="peg" contype="1" conaffinity="2"/>
    <body name="ring" pos="-0.018 0.012 0.008">
      <freejoint name="ring_free"/>
      <geom name="ring_wall_0" type="box" size="0.001 0.0138564 0.003" pos="0.007 0 0" euler="0 0 0" mass="0.000666667" material="ring" contype="2" conaffinity="5"/>
      <geom name="ring_wall_1" type="box" size="0.001 0.0138564 0.003" pos="-0.0035 0.00606218 0" euler="0 0 2.0943951" mass="0.000666667" material="ring" contype="2" conaffinity="5"/>
      <geom name="ring_wall_2" type="box" size="0.001 0.0138564 0.003" pos="-0.0035 -0.00606218 0" euler="0 0 4.1887902" mass="0.000666667" material="ring" contype="2" conaffinity="5"/>
    </body>
    <body name="instrument" pos="0 0 0" gravcomp="1">
      <inertial pos="0 0 0" mass="0.003" diaginertia="1e-7 1e-7 1e-7"/>
      <joint name="tool_x" type="slide" axis="1 0 0" range="-0.044 0.068" armature="0.02"/>
      <joint name="tool_y" type="slide" axis="0 1 0" range="-0.04 0.04" armature="0.02"/>
      <joint name="tool_z" type="slide" axis="0 0 1" range="0 0.08" armature="0.02"/>
      <body name="shaft" gravcomp="1">
        <joint name="roll" type="hinge" axis="0 0 1" range="-4.71239 4.71239" armature="1e-4"/>
        <geom name="shaft" type="cylinder" size="0.0025 0.03" pos="0 0 0.039" mass="0.048" material="shaft" contype="4" conaffinity="2"/>
        <body name="wrist" pos="0 0 0.009" gravcomp="1">
          <joint name="wrist_pitch" type="hinge" axis="1 0 0" range="-1.0472 1.0472" armature="1e-4"/>
          <joint name="wrist_yaw" type="hinge" axis="0 1 0" range="-1.0472 1.0472" armature="1e-4"/>
          <geom name="clevis" type="box" size="0.0065 0.00175 0.002" pos="0 0 -0.002" mass="0.003" material="clevis" contype="4" conaffinity="2"/>
          <site name="tip" pos="0 0 -0.009" size="0.001"/>
          <body name="jaw_left" pos="-0.0021 0 -0.004" gravcomp="1">
            <joint name="jaw_left" type="hinge" axis="0 1 0" range="-0.20944 0.610865" armature="2e-5"/>
            <geom name="jaw_left" type="box" size="0.0006 0.00125 0.005" pos="0 0 -0.005" mass="0.003" material="metal" contype="4" conaffinity="2"/>
          </body>
          <body name="jaw_right" pos="0.0021 0 -0.004" gravcomp="1">
            <joint name="jaw_right" type="hinge" axis="0 -1 0" range="-0.20944 0.610865" armature="2e-5"/>
            <geom name="jaw_right" type="box" size="0.0006 0.00125 0.005" pos="0 0 -0.005" mass="0.003" material="metal" contype="4" conaffinity="2"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="tool_x" joint="tool_x" kp="5000" kv="42" inheritrange="1"/>
    <position name="tool_y" joint="tool_y" kp="5000" kv="42" inheritrange="1"/>
    <position name="tool_z" joint="tool_z" kp="5000" kv="42" inheritrange="1"/>
    <position name="roll" joint="roll" kp="6" kv="0.05" inheritrange="1"/>
    <position name="wrist_pitch" joint="wrist_pitch" kp="6" kv="0.05" inheritrange="1"/>
    <position name="wrist_yaw" joint="wrist_yaw" kp="6" kv="0.05" inheritrange="1"/>
    <position name="jaw_left" joint="jaw_left" kp="0.5" kv="0.0063" inheritrange="1"/>
    <position name="jaw_right" joint="jaw_right" kp="0.5" kv="0.0063" inheritrange="1"/>
  </actuator>
</mujoco>

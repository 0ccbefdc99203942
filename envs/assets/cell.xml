<!-- The robot cell shared by every part and board: simulation options, lights, table, and the tool
     (flange + F/T sensor + gripper + two wrist cameras) driven through a stiff weld by a mocap
     reference. Lengths in metres. The scene builder adds the board and the held part. -->
<mujoco model="insertion_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0005" integrator="implicitfast" cone="elliptic" solver="Newton" iterations="30" ls_iterations="10">
    <flag warmstart="enable"/>
  </option>
  <size memory="8M"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="256" offheight="256" fovy="40"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.35 0.35 0.35" specular="0.05 0.05 0.05"/>
    <map znear="0.002" zfar="2.0"/>
  </visual>
  <default>
    <geom solref="0.001 1" solimp="0.95 0.99 0.0002" friction="0.3 0.005 0.0001"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
    <!-- Only the held part collides, and only with the board side (bit 1 of conaffinity). -->
    <default class="board">
      <geom contype="1" conaffinity="0" group="2"/>
    </default>
    <default class="part">
      <geom contype="0" conaffinity="1" group="0" density="1500"/>
    </default>
    <default class="servo_linear">
      <joint type="slide" armature="0.0" damping="0"/>
      <position kp="30000" kv="440" timeconst="0.004"/>
    </default>
    <default class="servo_angular">
      <joint type="hinge" armature="0.001" damping="0"/>
      <position kp="300" kv="2.0" timeconst="0.004"/>
    </default>
  </default>
  <worldbody>
    <light name="top" directional="true" pos="0 0 1" dir="0 0 -1" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1" castshadow="false"/>
    <geom name="table" class="visual" type="box" pos="0 0 -0.04" size="0.3 0.3 0.01" rgba="0.22 0.22 0.24 1"/>
    <!-- The stiff 6-DoF servo: joints x, y, z, yaw, pitch, roll (R = Rz Ry Rx) driven by position
         servos whose reference (the admittance output, updated at 500 Hz) is smoothed by a 4 ms
         first-order filter, as a robot's joint controller interpolates its set-points. -->
    <body name="carriage_x" gravcomp="1">
      <joint name="x" class="servo_linear" axis="1 0 0" range="-0.2 0.2"/>
      <inertial pos="0 0 0" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
      <body name="carriage_y" gravcomp="1">
        <joint name="y" class="servo_linear" axis="0 1 0" range="-0.2 0.2"/>
        <inertial pos="0 0 0" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
        <body name="carriage_z" gravcomp="1">
          <joint name="z" class="servo_linear" axis="0 0 1" range="-0.1 0.3"/>
          <inertial pos="0 0 0" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
          <body name="wrist_yaw" gravcomp="1">
            <joint name="yaw" class="servo_angular" axis="0 0 1"/>
            <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
            <body name="wrist_pitch" gravcomp="1">
              <joint name="pitch" class="servo_angular" axis="0 1 0"/>
              <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
    <!-- The tool frame origin is the tool centre point (TCP): the nominal lead-tip point. -->
    <body name="tool" gravcomp="1">
      <joint name="roll" class="servo_angular" axis="1 0 0"/>
      <inertial pos="0 0 0.09" mass="1.2" diaginertia="0.002 0.002 0.001"/>
      <geom name="flange" class="visual" type="cylinder" pos="0 0 0.105" size="0.03 0.005" rgba="0.6 0.6 0.62 1"/>
      <geom name="ft_sensor" class="visual" type="cylinder" pos="0 0 0.092" size="0.025 0.008" rgba="0.15 0.15 0.15 1"/>
      <!-- Side view for evaluation videos only (no observation reads it): moves with the tool, keeps a
           world-fixed orientation, looks at the TCP from -y, 24 deg above the board plane. -->
      <camera name="side" mode="track" pos="0 -0.055 0.025" xyaxes="1 0 0 0 0.414 0.910" fovy="30"/>
      <body name="gripper" gravcomp="1">
        <site name="ft" pos="0 0 0.084" size="0.002" group="4"/>
        <inertial pos="0 0 0.065" mass="0.4" diaginertia="0.0004 0.0004 0.0003"/>
        <geom name="gripper_base" class="visual" type="box" pos="0 0 0.072" size="0.03 0.02 0.012" rgba="0.25 0.25 0.3 1"/>
        <site name="tcp" pos="0 0 0" size="0.0005" group="4"/>
      </body>
    </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="x" joint="x" class="servo_linear"/>
    <position name="y" joint="y" class="servo_linear"/>
    <position name="z" joint="z" class="servo_linear"/>
    <position name="yaw" joint="yaw" class="servo_angular"/>
    <position name="pitch" joint="pitch" class="servo_angular"/>
    <position name="roll" joint="roll" class="servo_angular"/>
  </actuator>
  <sensor>
    <force name="ft_force" site="ft"/>
    <torque name="ft_torque" site="ft"/>
  </sensor>
</mujoco>

<!--
  Dual-arm robot with PR2-like 7-DOF arms (robot only).

  The articulated object, the weld that closes the chain, the wrist
  force/torque sensors and the solver options come from the scene builder
  (jaxident.plants.scene.build), attached between the end-effector sites
  r_ee (rod arm, index 1: the RIGHT arm) and l_ee (surface arm, index 2: the
  LEFT arm), as in Almeida & Karayiannidis. Joint order in qpos: right arm
  (7), left arm (7). Units: SI, angles in radians.

  Written from scratch for jaxident; only the kinematic dimensions follow the
  PR2 (shoulders 0.376 m apart, upper arm 0.4 m, forearm 0.321 m, joint limits).

  Joint servos: for every arm joint a position actuator (ctrl = the servo
  set point q_ref, which the plant integrates from the commanded joint
  velocity) and a velocity actuator, the servo's derivative term (ctrl = the
  velocity fed forward; the plant sends 0 by default, so it damps the
  measured velocity only: see jaxident/plants/mjx.py for why).
  The arm links carry gravcomp (a PR2 has a spring counterbalance); the hands
  do not, so the wrist sensors (at the sites r_ft, l_ft) feel their weight.
-->
<mujoco model="dual_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0005" gravity="0 0 -9.81"/>

  <visual>
    <global azimuth="150" elevation="-20"/>
  </visual>

  <default>
    <joint type="hinge"/>
    <geom contype="0" conaffinity="0" group="1"/>
    <site group="2"/>
    <default class="shoulder">
      <joint armature="0.1"/>
    </default>
    <default class="upper_arm">
      <joint armature="0.05"/>
    </default>
    <default class="wrist">
      <joint armature="0.02"/>
    </default>
    <default class="link">
      <geom rgba="0.75 0.75 0.78 1"/>
    </default>
    <default class="hand">
      <geom rgba="0.25 0.25 0.28 1"/>
    </default>
    <default class="ft">
      <site type="box" size="0.004 0.045 0.045" rgba="0.9 0.2 0.2 0.6"/>
    </default>
    <default class="ee">
      <site type="sphere" size="0.01" rgba="1 0.5 0 0.8"/>
    </default>
  </default>

  <worldbody>
    <light name="top" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="2 2 0.05" rgba="0.9 0.9 0.9 1" group="0"/>
    <!-- Fixed base and torso (no joints). -->
    <body name="torso" pos="0 0 0">
      <inertial pos="-0.1 0 0.6" mass="50" diaginertia="5 5 2"/>
      <geom name="base_geom" class="link" type="box" pos="-0.1 0 0.2" size="0.33 0.33 0.2"/>
      <geom name="torso_geom" class="link" type="box" pos="-0.1 0 0.75" size="0.12 0.16 0.35"/>
    </body>

    <!-- right arm: grasps the rod link (index 1) -->
    <body name="r_shoulder_pan_link" pos="0 -0.188 1.0" gravcomp="1">
      <joint name="r_shoulder_pan_joint" class="shoulder" axis="0 0 1" range="-2.2854 0.7146" damping="10"/>
      <inertial pos="-0.03 0 -0.12" mass="4.0" diaginertia="0.08 0.08 0.03"/>
      <geom class="link" type="cylinder" fromto="0 0 -0.25 0 0 0.05" size="0.1"/>
      <body name="r_shoulder_lift_link" pos="0.1 0 0" gravcomp="1">
        <joint name="r_shoulder_lift_joint" class="shoulder" axis="0 1 0" range="-0.5236 1.3963" damping="10"/>
        <inertial pos="0.02 0 0" mass="2.5" diaginertia="0.02 0.02 0.02"/>
        <geom class="link" type="sphere" size="0.09"/>
        <body name="r_upper_arm_roll_link" pos="0 0 0" gravcomp="1">
          <joint name="r_upper_arm_roll_joint" class="upper_arm" axis="1 0 0" range="-3.9 0.8" damping="0.1"/>
          <inertial pos="0.2 0 0" mass="3.0" diaginertia="0.01 0.045 0.045"/>
          <geom class="link" type="capsule" fromto="0.08 0 0 0.34 0 0" size="0.065"/>
          <body name="r_elbow_flex_link" pos="0.4 0 0" gravcomp="1">
            <joint name="r_elbow_flex_joint" class="upper_arm" axis="0 1 0" range="-2.3213 0" damping="1.0"/>
            <inertial pos="0 0 0" mass="1.0" diaginertia="0.004 0.004 0.004"/>
            <geom class="link" type="cylinder" fromto="0 -0.05 0 0 0.05 0" size="0.06"/>
            <body name="r_forearm_roll_link" pos="0 0 0" gravcomp="1">
              <joint name="r_forearm_roll_joint" class="wrist" axis="1 0 0" limited="false" damping="0.1"/>
              <inertial pos="0.15 0 0" mass="1.5" diaginertia="0.004 0.015 0.015"/>
              <geom class="link" type="capsule" fromto="0.06 0 0 0.26 0 0" size="0.05"/>
              <body name="r_wrist_flex_link" pos="0.321 0 0" gravcomp="1">
                <joint name="r_wrist_flex_joint" class="wrist" axis="0 1 0" range="-2.18 0" damping="0.1"/>
                <inertial pos="0 0 0" mass="0.5" diaginertia="0.0008 0.0008 0.0008"/>
                <geom class="link" type="cylinder" fromto="0 -0.035 0 0 0.035 0" size="0.035"/>
                <body name="r_wrist_roll_link" pos="0 0 0" gravcomp="1">
                  <joint name="r_wrist_roll_joint" class="wrist" axis="1 0 0" limited="false" damping="0.1"/>
                  <inertial pos="0.02 0 0" mass="0.1" diaginertia="0.0001 0.0001 0.0001"/>
                  <geom class="link" type="cylinder" fromto="0 0 0 0.03 0 0" size="0.04"/>
                  <!-- The hand hangs below the wrist force/torque sensor: no gravcomp, so
                       its weight loads the sensor and the servos, as on a real robot. -->
                  <body name="r_hand" pos="0.03 0 0" gravcomp="0">
                    <inertial pos="0.07 0 0" mass="0.6" diaginertia="0.001 0.0015 0.0015"/>
                    <geom class="hand" type="box" pos="0.06 0 0" size="0.06 0.045 0.025"/>
                    <geom class="hand" type="box" pos="0.13 0.025 0" size="0.025 0.006 0.01"/>
                    <geom class="hand" type="box" pos="0.13 -0.025 0" size="0.025 0.006 0.01"/>
                    <site name="r_ft" class="ft"/>
                    <site name="r_ee" class="ee" pos="0.15 0 0"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- left arm: grasps the surface link (index 2) -->
    <body name="l_shoulder_pan_link" pos="0 0.188 1.0" gravcomp="1">
      <joint name="l_shoulder_pan_joint" class="shoulder" axis="0 0 1" range="-0.7146 2.2854" damping="10"/>
      <inertial pos="-0.03 0 -0.12" mass="4.0" diaginertia="0.08 0.08 0.03"/>
      <geom class="link" type="cylinder" fromto="0 0 -0.25 0 0 0.05" size="0.1"/>
      <body name="l_shoulder_lift_link" pos="0.1 0 0" gravcomp="1">
        <joint name="l_shoulder_lift_joint" class="shoulder" axis="0 1 0" range="-0.5236 1.3963" damping="10"/>
        <inertial pos="0.02 0 0" mass="2.5" diaginertia="0.02 0.02 0.02"/>
        <geom class="link" type="sphere" size="0.09"/>
        <body name="l_upper_arm_roll_link" pos="0 0 0" gravcomp="1">
          <joint name="l_upper_arm_roll_joint" class="upper_arm" axis="1 0 0" range="-0.8 3.9" damping="0.1"/>
          <inertial pos="0.2 0 0" mass="3.0" diaginertia="0.01 0.045 0.045"/>
          <geom class="link" type="capsule" fromto="0.08 0 0 0.34 0 0" size="0.065"/>
          <body name="l_elbow_flex_link" pos="0.4 0 0" gravcomp="1">
            <joint name="l_elbow_flex_joint" class="upper_arm" axis="0 1 0" range="-2.3213 0" damping="1.0"/>
            <inertial pos="0 0 0" mass="1.0" diaginertia="0.004 0.004 0.004"/>
            <geom class="link" type="cylinder" fromto="0 -0.05 0 0 0.05 0" size="0.06"/>
            <body name="l_forearm_roll_link" pos="0 0 0" gravcomp="1">
              <joint name="l_forearm_roll_joint" class="wrist" axis="1 0 0" limited="false" damping="0.1"/>
              <inertial pos="0.15 0 0" mass="1.5" diaginertia="0.004 0.015 0.015"/>
              <geom class="link" type="capsule" fromto="0.06 0 0 0.26 0 0" size="0.05"/>
              <body name="l_wrist_flex_link" pos="0.321 0 0" gravcomp="1">
                <joint name="l_wrist_flex_joint" class="wrist" axis="0 1 0" range="-2.18 0" damping="0.1"/>
                <inertial pos="0 0 0" mass="0.5" diaginertia="0.0008 0.0008 0.0008"/>
                <geom class="link" type="cylinder" fromto="0 -0.035 0 0 0.035 0" size="0.035"/>
                <body name="l_wrist_roll_link" pos="0 0 0" gravcomp="1">
                  <joint name="l_wrist_roll_joint" class="wrist" axis="1 0 0" limited="false" damping="0.1"/>
                  <inertial pos="0.02 0 0" mass="0.1" diaginertia="0.0001 0.0001 0.0001"/>
                  <geom class="link" type="cylinder" fromto="0 0 0 0.03 0 0" size="0.04"/>
                  <!-- The hand hangs below the wrist force/torque sensor: no gravcomp, so
                       its weight loads the sensor and the servos, as on a real robot. -->
                  <body name="l_hand" pos="0.03 0 0" gravcomp="0">
                    <inertial pos="0.07 0 0" mass="0.6" diaginertia="0.001 0.0015 0.0015"/>
                    <geom class="hand" type="box" pos="0.06 0 0" size="0.06 0.045 0.025"/>
                    <geom class="hand" type="box" pos="0.13 0.025 0" size="0.025 0.006 0.01"/>
                    <geom class="hand" type="box" pos="0.13 -0.025 0" size="0.025 0.006 0.01"/>
                    <site name="l_ft" class="ft"/>
                    <site name="l_ee" class="ee" pos="0.15 0 0"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="r_shoulder_pan_pos" joint="r_shoulder_pan_joint" kp="2000"/>
    <position name="r_shoulder_lift_pos" joint="r_shoulder_lift_joint" kp="2000"/>
    <position name="r_upper_arm_roll_pos" joint="r_upper_arm_roll_joint" kp="800"/>
    <position name="r_elbow_flex_pos" joint="r_elbow_flex_joint" kp="800"/>
    <position name="r_forearm_roll_pos" joint="r_forearm_roll_joint" kp="200"/>
    <position name="r_wrist_flex_pos" joint="r_wrist_flex_joint" kp="200"/>
    <position name="r_wrist_roll_pos" joint="r_wrist_roll_joint" kp="100"/>
    <position name="l_shoulder_pan_pos" joint="l_shoulder_pan_joint" kp="2000"/>
    <position name="l_shoulder_lift_pos" joint="l_shoulder_lift_joint" kp="2000"/>
    <position name="l_upper_arm_roll_pos" joint="l_upper_arm_roll_joint" kp="800"/>
    <position name="l_elbow_flex_pos" joint="l_elbow_flex_joint" kp="800"/>
    <position name="l_forearm_roll_pos" joint="l_forearm_roll_joint" kp="200"/>
    <position name="l_wrist_flex_pos" joint="l_wrist_flex_joint" kp="200"/>
    <position name="l_wrist_roll_pos" joint="l_wrist_roll_joint" kp="100"/>
    <velocity name="r_shoulder_pan_vel" joint="r_shoulder_pan_joint" kv="60"/>
    <velocity name="r_shoulder_lift_vel" joint="r_shoulder_lift_joint" kv="50"/>
    <velocity name="r_upper_arm_roll_vel" joint="r_upper_arm_roll_joint" kv="25"/>
    <velocity name="r_elbow_flex_vel" joint="r_elbow_flex_joint" kv="20"/>
    <velocity name="r_forearm_roll_vel" joint="r_forearm_roll_joint" kv="3"/>
    <velocity name="r_wrist_flex_vel" joint="r_wrist_flex_joint" kv="3"/>
    <velocity name="r_wrist_roll_vel" joint="r_wrist_roll_joint" kv="1.5"/>
    <velocity name="l_shoulder_pan_vel" joint="l_shoulder_pan_joint" kv="60"/>
    <velocity name="l_shoulder_lift_vel" joint="l_shoulder_lift_joint" kv="50"/>
    <velocity name="l_upper_arm_roll_vel" joint="l_upper_arm_roll_joint" kv="25"/>
    <velocity name="l_elbow_flex_vel" joint="l_elbow_flex_joint" kv="20"/>
    <velocity name="l_forearm_roll_vel" joint="l_forearm_roll_joint" kv="3"/>
    <velocity name="l_wrist_flex_vel" joint="l_wrist_flex_joint" kv="3"/>
    <velocity name="l_wrist_roll_vel" joint="l_wrist_roll_joint" kv="1.5"/>
  </actuator>

  <keyframe>
    <!-- Both hands in front of the robot, facing each other. -->
    <key name="home" qpos="-0.7557 0.0583 -1.8086 -1.4929 0.1778 -0.8483 1.2465 0.8161 0.0968 1.8070 -1.8882 -2.7501 -0.7216 1.2774" ctrl="-0.7557 0.0583 -1.8086 -1.4929 0.1778 -0.8483 1.2465 0.8161 0.0968 1.8070 -1.8882 -2.7501 -0.7216 1.2774 0 0 0 0 0 0 0 0 0 0 0 0 0 0"/>
  </keyframe>
</mujoco>

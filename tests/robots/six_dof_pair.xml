<!--
  Test robot for jaxident's scene builder: two 6-joint arms (pan, lift,
  elbow, three wrist joints; link offsets and joint ranges unlike the
  PR2-like robot's) on separate pedestals 0.9 m apart, with their own
  position servos and velocity dampers. Arm "a" (y < 0) holds the rod,
  arm "b" (y > 0) the surface. No home keyframe: the builder searches the
  nominal grasp from qpos0 (arms stretched forward).
-->
<mujoco model="six_dof_pair">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0005"/>
  <default>
    <joint type="hinge"/>
    <geom contype="0" conaffinity="0" group="1"/>
    <default class="big"><joint armature="0.1" damping="5"/></default>
    <default class="mid"><joint armature="0.05" damping="1"/></default>
    <default class="small"><joint armature="0.02" damping="0.1"/></default>
    <default class="link"><geom rgba="0.6 0.65 0.7 1"/></default>
    <default class="hand"><geom rgba="0.2 0.2 0.25 1"/></default>
    <default class="ft"><site type="box" size="0.004 0.04 0.04"/></default>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="2 2 0.05"/>
    <!-- a: 6-joint arm on its own pedestal -->
    <body name="a_base" pos="0 -0.45 0.75">
      <geom class="link" type="cylinder" fromto="0 0 -0.75 0 0 0" size="0.08"/>
      <body name="a_shoulder" pos="0 0 0.09" gravcomp="1">
        <joint name="a_pan" class="big" axis="0 0 1" range="-3.0 3.0"/>
        <inertial pos="0 0 0" mass="3.0" diaginertia="0.01 0.01 0.008"/>
        <geom class="link" type="cylinder" fromto="0 0 -0.06 0 0 0.06" size="0.06"/>
        <body name="a_upper" pos="0 -0.135 0" gravcomp="1">
          <joint name="a_lift" class="big" axis="0 1 0" range="-2.6 1.2"/>
          <inertial pos="0.21 0 0" mass="5.0" diaginertia="0.01 0.08 0.08"/>
          <geom class="link" type="capsule" fromto="0 0 0 0.425 0 0" size="0.055"/>
          <body name="a_fore" pos="0.425 0.12 0" gravcomp="1">
            <joint name="a_elbow" class="mid" axis="0 1 0" range="-2.9 2.9"/>
            <inertial pos="0.2 0 0" mass="2.2" diaginertia="0.004 0.03 0.03"/>
            <geom class="link" type="capsule" fromto="0 0 0 0.39 0 0" size="0.045"/>
            <body name="a_wrist1" pos="0.39 -0.09 0" gravcomp="1">
              <joint name="a_wrist1" class="small" axis="0 1 0" range="-3.1 3.1"/>
              <inertial pos="0 0 0" mass="0.8" diaginertia="0.0012 0.0012 0.0012"/>
              <geom class="link" type="cylinder" fromto="0 -0.04 0 0 0.04 0" size="0.04"/>
              <body name="a_wrist2" pos="0.095 0 0" gravcomp="1">
                <joint name="a_wrist2" class="small" axis="0 0 1" range="-3.1 3.1"/>
                <inertial pos="0 0 0" mass="0.8" diaginertia="0.0012 0.0012 0.0012"/>
                <geom class="link" type="cylinder" fromto="0 0 -0.04 0 0 0.04" size="0.04"/>
                <body name="a_wrist3" pos="0.08 0 0" gravcomp="1">
                  <joint name="a_wrist3" class="small" axis="1 0 0" range="-3.1 3.1"/>
                  <inertial pos="0.01 0 0" mass="0.3" diaginertia="0.0003 0.0003 0.0003"/>
                  <geom class="link" type="cylinder" fromto="0 0 0 0.03 0 0" size="0.035"/>
                  <body name="a_tool" pos="0.03 0 0">
                    <inertial pos="0.06 0 0" mass="0.5" diaginertia="0.0008 0.001 0.001"/>
                    <geom class="hand" type="box" pos="0.05 0 0" size="0.05 0.04 0.03"/>
                    <site name="a_flange" class="ft"/>
                    <site name="a_tcp" pos="0.12 0 0" size="0.01"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <!-- b: 6-joint arm on its own pedestal -->
    <body name="b_base" pos="0 0.45 0.75">
      <geom class="link" type="cylinder" fromto="0 0 -0.75 0 0 0" size="0.08"/>
      <body name="b_shoulder" pos="0 0 0.09" gravcomp="1">
        <joint name="b_pan" class="big" axis="0 0 1" range="-3.0 3.0"/>
        <inertial pos="0 0 0" mass="3.0" diaginertia="0.01 0.01 0.008"/>
        <geom class="link" type="cylinder" fromto="0 0 -0.06 0 0 0.06" size="0.06"/>
        <body name="b_upper" pos="0 0.135 0" gravcomp="1">
          <joint name="b_lift" class="big" axis="0 1 0" range="-2.6 1.2"/>
          <inertial pos="0.21 0 0" mass="5.0" diaginertia="0.01 0.08 0.08"/>
          <geom class="link" type="capsule" fromto="0 0 0 0.425 0 0" size="0.055"/>
          <body name="b_fore" pos="0.425 -0.12 0" gravcomp="1">
            <joint name="b_elbow" class="mid" axis="0 1 0" range="-2.9 2.9"/>
            <inertial pos="0.2 0 0" mass="2.2" diaginertia="0.004 0.03 0.03"/>
            <geom class="link" type="capsule" fromto="0 0 0 0.39 0 0" size="0.045"/>
            <body name="b_wrist1" pos="0.39 0.09 0" gravcomp="1">
              <joint name="b_wrist1" class="small" axis="0 1 0" range="-3.1 3.1"/>
              <inertial pos="0 0 0" mass="0.8" diaginertia="0.0012 0.0012 0.0012"/>
              <geom class="link" type="cylinder" fromto="0 -0.04 0 0 0.04 0" size="0.04"/>
              <body name="b_wrist2" pos="0.095 0 0" gravcomp="1">
                <joint name="b_wrist2" class="small" axis="0 0 1" range="-3.1 3.1"/>
                <inertial pos="0 0 0" mass="0.8" diaginertia="0.0012 0.0012 0.0012"/>
                <geom class="link" type="cylinder" fromto="0 0 -0.04 0 0 0.04" size="0.04"/>
                <body name="b_wrist3" pos="0.08 0 0" gravcomp="1">
                  <joint name="b_wrist3" class="small" axis="1 0 0" range="-3.1 3.1"/>
                  <inertial pos="0.01 0 0" mass="0.3" diaginertia="0.0003 0.0003 0.0003"/>
                  <geom class="link" type="cylinder" fromto="0 0 0 0.03 0 0" size="0.035"/>
                  <body name="b_tool" pos="0.03 0 0">
                    <inertial pos="0.06 0 0" mass="0.5" diaginertia="0.0008 0.001 0.001"/>
                    <geom class="hand" type="box" pos="0.05 0 0" size="0.05 0.04 0.03"/>
                    <site name="b_flange" class="ft"/>
                    <site name="b_tcp" pos="0.12 0 0" size="0.01"/>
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
    <position name="a_pan_servo" joint="a_pan" kp="1500"/>
    <velocity name="a_pan_damper" joint="a_pan" kv="50"/>
    <position name="a_lift_servo" joint="a_lift" kp="1500"/>
    <velocity name="a_lift_damper" joint="a_lift" kv="50"/>
    <position name="a_elbow_servo" joint="a_elbow" kp="800"/>
    <velocity name="a_elbow_damper" joint="a_elbow" kv="25"/>
    <position name="a_wrist1_servo" joint="a_wrist1" kp="150"/>
    <velocity name="a_wrist1_damper" joint="a_wrist1" kv="3"/>
    <position name="a_wrist2_servo" joint="a_wrist2" kp="150"/>
    <velocity name="a_wrist2_damper" joint="a_wrist2" kv="3"/>
    <position name="a_wrist3_servo" joint="a_wrist3" kp="80"/>
    <velocity name="a_wrist3_damper" joint="a_wrist3" kv="1.5"/>
    <position name="b_pan_servo" joint="b_pan" kp="1500"/>
    <velocity name="b_pan_damper" joint="b_pan" kv="50"/>
    <position name="b_lift_servo" joint="b_lift" kp="1500"/>
    <velocity name="b_lift_damper" joint="b_lift" kv="50"/>
    <position name="b_elbow_servo" joint="b_elbow" kp="800"/>
    <velocity name="b_elbow_damper" joint="b_elbow" kv="25"/>
    <position name="b_wrist1_servo" joint="b_wrist1" kp="150"/>
    <velocity name="b_wrist1_damper" joint="b_wrist1" kv="3"/>
    <position name="b_wrist2_servo" joint="b_wrist2" kp="150"/>
    <velocity name="b_wrist2_damper" joint="b_wrist2" kv="3"/>
    <position name="b_wrist3_servo" joint="b_wrist3" kp="80"/>
    <velocity name="b_wrist3_damper" joint="b_wrist3" kv="1.5"/>
  </actuator>
</mujoco>

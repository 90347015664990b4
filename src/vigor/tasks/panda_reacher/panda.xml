<!--
  Franka Emika Panda arm (no gripper actuation), written for vigor from the public kinematic parameters of the
  Panda URDF (the chain the original VIGOR code uses). Primitive geoms only, no meshes.

  Kinematics: body linkI is the frame of jointI (pos = the joint origin's xyz, xyaxes = its roll of +-pi/2
  about x, exact), every joint turns about its local z. hand = panda_link8 (0.107 along link7's z) turned
  by -pi/4 about z; the site grasptarget is 0.105 further along z (panda_grasptarget). With joint7 = 0,
  site_xpos of grasptarget equals vigor.tasks.panda_kinematics.grasp_target to 1e-15.

  For simulated tasks (e.g. the Box Pusher): the base sits at the world origin, there is no floor, light or
  option element (the including scene adds them); a rod or tool can be attached to the body "hand".
  * Masses: the Panda's published link masses, spread over the geoms (inertias follow from the geoms).
  * gravcomp="1" on the moving bodies: like the real arm's controller, gravity is compensated, so the
    position servos only track (without it joint 2 sags by ~0.007 rad). A body attached to "hand" does not
    inherit it.
  * Actuators actuator1..7: position servos on joint1..7, ctrl = target angle (rad, ctrlrange = joint
    range). kp 4500/4500/3500/3500/2000/2000/2000 N m/rad, kv 90/90/70/70/20/20/20 N m s/rad (damping
    ratio about 0.5-0.7 at the start posture: a 0.1 rad step settles in ~0.05 s with ~4 % overshoot), force
    limited to the Panda's torque limits (87 N m for joints 1-4, 12 N m for 5-7). kv is kept below the
    explicit-Euler stability bound kv * dt / I < 2 of the lightest joint inertia I (~0.2 kg m^2 at the
    wrist) at the default timestep 0.002 s: kv = kp / 10 chatters there (fine with integrator
    "implicitfast"). Joints have armature 0.1 kg m^2 (reflected rotor inertia) and damping 1 N m s/rad.
  * Collisions: arm geoms have contype 2 / conaffinity 1, so they do not collide with each other, only
    with scene geoms of the default contype 1 (table, box, rod).
  * Angles are in radians (compiler angle="radian"); an including file must also use radians.
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="panda">
      <joint type="hinge" axis="0 0 1" armature="0.1" damping="1"/>
      <geom type="capsule" contype="2" conaffinity="1" rgba="0.9 0.9 0.9 1" condim="3" friction="1 0.005 0.0001"/>
      <site group="3" rgba="1 0 0 1" size="0.01"/>
      <default class="panda_dark">
        <geom rgba="0.25 0.25 0.25 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link0" childclass="panda">
      <geom name="link0_base" type="cylinder" fromto="0 0 0 0 0 0.14" size="0.09" mass="3.06" class="panda_dark"/>
      <body name="link1" pos="0 0 0.333" gravcomp="1">
        <joint name="joint1" range="-2.9671 2.9671"/>
        <geom name="link1_column" fromto="0 0 -0.19 0 0 -0.04" size="0.065" mass="4.97"/>
        <body name="link2" xyaxes="1 0 0 0 0 -1" gravcomp="1">
          <joint name="joint2" range="-1.8326 1.8326"/>
          <geom name="link2_shoulder" fromto="0 0 -0.06 0 0 0.06" size="0.06" mass="0.3"/>
          <geom name="link2_arm" fromto="0 0 0 0 -0.18 0" size="0.06" mass="0.346"/>
          <body name="link3" pos="0 -0.316 0" xyaxes="1 0 0 0 0 1" gravcomp="1">
            <joint name="joint3" range="-2.9671 2.9671"/>
            <geom name="link3_arm" fromto="0 0 -0.14 0 0 -0.02" size="0.06" mass="2.2"/>
            <geom name="link3_elbow" fromto="0 0 0 0.0825 0 0" size="0.055" mass="1.03"/>
            <body name="link4" pos="0.0825 0 0" xyaxes="1 0 0 0 0 1" gravcomp="1">
              <joint name="joint4" range="-3.1416 0.0873"/>
              <geom name="link4_elbow" fromto="0 0 -0.055 0 0 0.055" size="0.055" mass="1.8" class="panda_dark"/>
              <geom name="link4_arm" fromto="0 0 0 -0.0825 0.06 0" size="0.055" mass="1.79"/>
              <body name="link5" pos="-0.0825 0.384 0" xyaxes="1 0 0 0 0 -1" gravcomp="1">
                <joint name="joint5" range="-2.9671 2.9671"/>
                <geom name="link5_forearm" fromto="0 0 -0.31 0 0 -0.06" size="0.05" mass="1.23"/>
                <body name="link6" xyaxes="1 0 0 0 0 1" gravcomp="1">
                  <joint name="joint6" range="-0.0873 3.8223"/>
                  <geom name="link6_wrist" fromto="0 0 -0.05 0 0 0.03" size="0.05" mass="0.9" class="panda_dark"/>
                  <geom name="link6_arm" fromto="0 0 0 0.088 0 0" size="0.045" mass="0.77"/>
                  <body name="link7" pos="0.088 0 0" xyaxes="1 0 0 0 0 1" gravcomp="1">
                    <joint name="joint7" range="-2.9671 2.9671"/>
                    <geom name="link7_flange" type="cylinder" fromto="0 0 -0.04 0 0 0.1" size="0.045" mass="0.74"/>
                    <body name="hand" pos="0 0 0.107" xyaxes="1 -1 0 1 1 0" gravcomp="1">
                      <geom name="hand_body" type="box" pos="0 0 0.03" size="0.02 0.1 0.03" mass="0.6" class="panda_dark"/>
                      <geom name="hand_finger_left" type="box" pos="0 0.02 0.08" size="0.01 0.008 0.025" mass="0.065"/>
                      <geom name="hand_finger_right" type="box" pos="0 -0.02 0.08" size="0.01 0.008 0.025" mass="0.065"/>
                      <site name="grasptarget" pos="0 0 0.105"/>
                    </body>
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
    <position name="actuator1" joint="joint1" kp="4500" kv="90" ctrlrange="-2.9671 2.9671" forcerange="-87 87"/>
    <position name="actuator2" joint="joint2" kp="4500" kv="90" ctrlrange="-1.8326 1.8326" forcerange="-87 87"/>
    <position name="actuator3" joint="joint3" kp="3500" kv="70" ctrlrange="-2.9671 2.9671" forcerange="-87 87"/>
    <position name="actuator4" joint="joint4" kp="3500" kv="70" ctrlrange="-3.1416 0.0873" forcerange="-87 87"/>
    <position name="actuator5" joint="joint5" kp="2000" kv="20" ctrlrange="-2.9671 2.9671" forcerange="-12 12"/>
    <position name="actuator6" joint="joint6" kp="2000" kv="20" ctrlrange="-0.0873 3.8223" forcerange="-12 12"/>
    <position name="actuator7" joint="joint7" kp="2000" kv="20" ctrlrange="-2.9671 2.9671" forcerange="-12 12"/>
  </actuator>
</mujoco>

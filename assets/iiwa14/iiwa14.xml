<!--
  KUKA LBR iiwa 14 R820, authored for wiper_sim from the public numbers in shared/FACTS.md
  (no third-party meshes or files). Units: metres, kilograms, radians.

  Kinematics: each child frame is offset from its parent by the FACTS.md table (xyz, rpy). The rpy of the table is
  the URDF convention R = Rz(yaw) Ry(pitch) Rx(roll); it is written here as quaternions (w x y z):
    rpy (pi/2, 0, pi)  and  rpy (-pi/2, pi, 0)  ->  quat 0 0 0.70710678 0.70710678  (the same rotation)
    rpy (pi/2, 0, 0)                            ->  quat 0.70710678 0.70710678 0 0
  Every joint axis is its body's local z. At q = 0 the world axes are +z, +y, +z, -y, +z, +y, +z and the heights
  are A2 0.36 m, A4 0.78 m, A6 1.18 m, flange 1.306 m (tests/test_kinematics.py checks this).

  Dynamics: link masses from the Drake model (5.0, 5.76, 6.35, 3.5, 3.5, 3.5, 1.8, 1.2 kg for links 0-7, 30.61 kg in
  all; KUKA quotes 29.9 kg); inertias and centres of mass are this project's solid-cylinder estimates of the links.
  Joint damping 1.0 / 0.5 N m s/rad and armature 0.1 kg m^2 keep a 2 ms implicitfast step stable.

  Control: `general` actuators as joint impedance, tau = kp (ctrl - q) - kv qdot, clamped to the iiwa torque limits.
  Gravity compensation: every body has gravcomp="1" and every joint actuatorgravcomp="true", so the compensation is
  part of qfrc_actuator (clamped by actuatorfrcrange) and the `jointactuatorfrc` torque sensors read it, as an iiwa's
  joint torque sensors read the gravity torques.

  Contacts: collision geoms (group 3) have contype 4, conaffinity 1: they touch the environment (plate, floor;
  contype 1) but never each other nor the gripper. Visual geoms (group 2) do not collide.
-->
<mujoco model="iiwa14">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="iiwa">
      <joint type="hinge" axis="0 0 1" armature="0.1" damping="1.0" actuatorgravcomp="true"
             actuatorfrclimited="true" limited="true"/>
      <general dyntype="none" gaintype="fixed" biastype="affine" forcelimited="true" ctrllimited="false"/>
      <default class="iiwa_wrist">
        <joint damping="0.5"/>
      </default>
      <default class="iiwa_visual">
        <geom group="2" contype="0" conaffinity="0" material="iiwa_orange"/>
        <default class="iiwa_visual_grey">
          <geom material="iiwa_grey"/>
        </default>
        <default class="iiwa_visual_dark">
          <geom material="iiwa_dark"/>
        </default>
      </default>
      <default class="iiwa_collision">
        <geom group="3" contype="4" conaffinity="1" rgba="0.2 0.6 0.9 0.4" condim="3"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="iiwa_orange" rgba="0.96 0.42 0.05 1" specular="0.5" shininess="0.6"/>
    <material name="iiwa_grey" rgba="0.72 0.73 0.75 1" specular="0.6" shininess="0.7"/>
    <material name="iiwa_dark" rgba="0.16 0.16 0.17 1" specular="0.3" shininess="0.4"/>
  </asset>

  <custom>
    <!-- For the controller: A1..A7 velocity limits, 85 85 100 75 130 135 135 deg/s in rad/s. -->
    <numeric name="iiwa_velocity_limits_rad_s"
             data="1.4835298642 1.4835298642 1.7453292520 1.3089969390 2.2689280276 2.3561944902 2.3561944902"/>
    <!-- A1..A7 torque limits (N m), as in the actuators' forcerange. -->
    <numeric name="iiwa_torque_limits_nm" data="320 320 176 176 110 40 40"/>
  </custom>

  <worldbody>
    <body name="iiwa_link_0" childclass="iiwa" gravcomp="1">
      <inertial pos="-0.015 0 0.07" mass="5.0" diaginertia="0.0232 0.0232 0.025"/>
      <!-- base: foot plate, body, cable connector, A1 ring -->
      <geom class="iiwa_visual_dark" type="cylinder" size="0.112 0.01" pos="0 0 0.01"/>
      <geom class="iiwa_visual_grey" type="cylinder" size="0.092 0.0665" pos="0 0 0.0865"/>
      <geom class="iiwa_visual_grey" type="box" size="0.035 0.045 0.035" pos="-0.105 0 0.055"/>
      <geom class="iiwa_visual_dark" type="cylinder" size="0.02 0.01" pos="-0.145 0 0.055" quat="0.70710678 0 0.70710678 0"/>
      <geom class="iiwa_visual_dark" type="cylinder" size="0.08 0.006" pos="0 0 0.1515"/>
      <geom class="iiwa_collision" name="iiwa_link_0_collision" type="cylinder" size="0.1 0.075" pos="0 0 0.075"/>

      <body name="iiwa_link_1" pos="0 0 0.1575" gravcomp="1">
        <inertial pos="0 -0.01 0.11" mass="5.76" diaginertia="0.02715 0.02715 0.01493"/>
        <joint name="iiwa_joint_1" range="-2.9670597284 2.9670597284" actuatorfrcrange="-320 320"/>
        <geom class="iiwa_visual" type="cylinder" size="0.072 0.1" pos="0 0 0.1025"/>
        <geom class="iiwa_visual_grey" type="cylinder" size="0.076 0.008" pos="0 0 0.01"/>
        <geom class="iiwa_collision" name="iiwa_link_1_collision" type="capsule" size="0.072"
              fromto="0 0 0.075 0 0 0.2025"/>

        <body name="iiwa_link_2" pos="0 0 0.2025" quat="0 0 0.70710678 0.70710678" gravcomp="1">
          <inertial pos="0 0.085 0" mass="6.35" diaginertia="0.0299 0.01556 0.0299"/>
          <joint name="iiwa_joint_2" range="-2.0943951024 2.0943951024" actuatorfrcrange="-320 320"/>
          <!-- A2 housing: an orange drum along the axis with grey end caps -->
          <geom class="iiwa_visual" type="cylinder" size="0.074 0.073"/>
          <geom class="iiwa_visual_grey" type="cylinder" size="0.056 0.0755"/>
          <geom class="iiwa_visual_dark" type="cylinder" size="0.03 0.0765"/>
          <geom class="iiwa_visual" type="cylinder" size="0.07 0.1" pos="0 0.1 0" quat="0.70710678 0.70710678 0 0"/>
          <geom class="iiwa_visual_grey" type="cylinder" size="0.073 0.007" pos="0 0.1975 0" quat="0.70710678 0.70710678 0 0"/>
          <geom class="iiwa_collision" name="iiwa_link_2_collision" type="capsule" size="0.07"
                fromto="0 0.0 0 0 0.16 0"/>

          <body name="iiwa_link_3" pos="0 0.2045 0" quat="0 0 0.70710678 0.70710678" gravcomp="1">
            <inertial pos="0 0.0 0.12" mass="3.5" diaginertia="0.01759 0.01759 0.00809"/>
            <joint name="iiwa_joint_3" range="-2.9670597284 2.9670597284" actuatorfrcrange="-176 176"/>
            <geom class="iiwa_visual" type="cylinder" size="0.068 0.1" pos="0 0 0.1155"/>
            <geom class="iiwa_collision" name="iiwa_link_3_collision" type="capsule" size="0.068"
                  fromto="0 0 0.06 0 0 0.2155"/>

            <body name="iiwa_link_4" pos="0 0 0.2155" quat="0.70710678 0.70710678 0 0" gravcomp="1">
              <inertial pos="0 0.075 0" mass="3.5" diaginertia="0.01363 0.00739 0.01363"/>
              <joint name="iiwa_joint_4" range="-2.0943951024 2.0943951024" actuatorfrcrange="-176 176"/>
              <geom class="iiwa_visual" type="cylinder" size="0.07 0.069"/>
              <geom class="iiwa_visual_grey" type="cylinder" size="0.053 0.0715"/>
              <geom class="iiwa_visual_dark" type="cylinder" size="0.028 0.0725"/>
              <geom class="iiwa_visual" type="cylinder" size="0.065 0.09" pos="0 0.09 0" quat="0.70710678 0.70710678 0 0"/>
              <geom class="iiwa_visual_grey" type="cylinder" size="0.068 0.007" pos="0 0.1775 0" quat="0.70710678 0.70710678 0 0"/>
              <geom class="iiwa_collision" name="iiwa_link_4_collision" type="capsule" size="0.065"
                    fromto="0 0.0 0 0 0.15 0"/>

              <body name="iiwa_link_5" pos="0 0.1845 0" quat="0 0 0.70710678 0.70710678" gravcomp="1">
                <inertial pos="0 0 0.11" mass="3.5" diaginertia="0.01691 0.01691 0.00673"/>
                <joint name="iiwa_joint_5" class="iiwa_wrist" range="-2.9670597284 2.9670597284"
                       actuatorfrcrange="-110 110"/>
                <geom class="iiwa_visual" type="cylinder" size="0.062 0.1" pos="0 0 0.1155"/>
                <geom class="iiwa_collision" name="iiwa_link_5_collision" type="capsule" size="0.062"
                      fromto="0 0 0.06 0 0 0.2155"/>

                <body name="iiwa_link_6" pos="0 0 0.2155" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                  <inertial pos="0 0.02 0" mass="1.8" diaginertia="0.0036 0.0030 0.0036"/>
                  <joint name="iiwa_joint_6" class="iiwa_wrist" range="-2.0943951024 2.0943951024"
                         actuatorfrcrange="-40 40"/>
                  <geom class="iiwa_visual" type="cylinder" size="0.064 0.063"/>
                  <geom class="iiwa_visual_grey" type="cylinder" size="0.048 0.0655"/>
                  <geom class="iiwa_visual_dark" type="cylinder" size="0.025 0.0665"/>
                  <geom class="iiwa_visual" type="cylinder" size="0.056 0.0375" pos="0 0.0375 0" quat="0.70710678 0.70710678 0 0"/>
                  <geom class="iiwa_collision" name="iiwa_link_6_collision" type="sphere" size="0.062" pos="0 0.02 0"/>

                  <body name="iiwa_link_7" pos="0 0.081 0" quat="0 0 0.70710678 0.70710678" gravcomp="1">
                    <inertial pos="0 0 0.02" mass="1.2" diaginertia="0.00095 0.00095 0.0015"/>
                    <joint name="iiwa_joint_7" class="iiwa_wrist" range="-3.0543261910 3.0543261910"
                           actuatorfrcrange="-40 40"/>
                    <geom class="iiwa_visual_grey" type="cylinder" size="0.05 0.016" pos="0 0 0.016"/>
                    <geom class="iiwa_visual_dark" type="cylinder" size="0.04 0.0145" pos="0 0 0.0305"/>
                    <geom class="iiwa_visual_grey" type="cylinder" size="0.031 0.0005" pos="0 0 0.0445"/>
                    <geom class="iiwa_collision" name="iiwa_link_7_collision" type="cylinder" size="0.05 0.0225"
                          pos="0 0 0.0225"/>
                    <!-- media flange: 0.045 m along link 7's z, z out of the flange -->
                    <site name="flange" pos="0 0 0.045" size="0.01" group="4" rgba="1 1 0 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- Joint impedance: tau = kp (ctrl - q) - kv qdot; kp 1500 N m/rad, kv = 2 * 0.9 * sqrt(kp * I) with I a
       joint-space inertia estimate at reach (4, 4, 0.3, 1.5, 0.15, 0.2, 0.11 kg m^2, armature included). -->
  <actuator>
    <general class="iiwa" name="iiwa_act_1" joint="iiwa_joint_1" gainprm="1500" biasprm="0 -1500 -140" forcerange="-320 320"/>
    <general class="iiwa" name="iiwa_act_2" joint="iiwa_joint_2" gainprm="1500" biasprm="0 -1500 -140" forcerange="-320 320"/>
    <general class="iiwa" name="iiwa_act_3" joint="iiwa_joint_3" gainprm="1500" biasprm="0 -1500 -40" forcerange="-176 176"/>
    <general class="iiwa" name="iiwa_act_4" joint="iiwa_joint_4" gainprm="1500" biasprm="0 -1500 -85" forcerange="-176 176"/>
    <general class="iiwa" name="iiwa_act_5" joint="iiwa_joint_5" gainprm="1500" biasprm="0 -1500 -27" forcerange="-110 110"/>
    <general class="iiwa" name="iiwa_act_6" joint="iiwa_joint_6" gainprm="1500" biasprm="0 -1500 -30" forcerange="-40 40"/>
    <general class="iiwa" name="iiwa_act_7" joint="iiwa_joint_7" gainprm="1500" biasprm="0 -1500 -23" forcerange="-40 40"/>
  </actuator>

  <sensor>
    <jointactuatorfrc name="iiwa_torque_1" joint="iiwa_joint_1"/>
    <jointactuatorfrc name="iiwa_torque_2" joint="iiwa_joint_2"/>
    <jointactuatorfrc name="iiwa_torque_3" joint="iiwa_joint_3"/>
    <jointactuatorfrc name="iiwa_torque_4" joint="iiwa_joint_4"/>
    <jointactuatorfrc name="iiwa_torque_5" joint="iiwa_joint_5"/>
    <jointactuatorfrc name="iiwa_torque_6" joint="iiwa_joint_6"/>
    <jointactuatorfrc name="iiwa_torque_7" joint="iiwa_joint_7"/>
  </sensor>
</mujoco>

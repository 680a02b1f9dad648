<!--
  SAKE Robotics EZGripper Dual Gen2 holding a wiping tool, with the ultrasonic humidifier and the RGB camera mounted
  at the bottom of the gripper. Authored for wiper_sim from the sizes in shared/FACTS.md (no third-party meshes).

  Root body `ezgripper`: its frame is the iiwa flange frame (attach it at site `flange`). Tool frame convention
  (docs/CONTRACTS.md): z = approach, y = down in the gripper camera image (the humidifier and camera side),
  x = y cross z; the fingers open along x.

  Layout along the approach (+z), from the flange:
    0.000-0.010  flange adapter (ft_site at z = 0.005, between flange and palm)
    0.010-0.085  palm, 81.7 (x) x 86.5 (y) x 75 (z) mm, 0.3 kg
    0.0826       finger knuckles at x = +-0.03 (0.0726 m from the palm base); second pivots 0.052 m further
    0.125-0.185  tool holder block clamped between the distal finger links
    0.185-0.210  sponge pad `wiper_pad`, 40 (x) x 60 (y) x 25 (z) mm; its front face is site `wiper` (z = 0.210)
    0.190        humidifier outlet, site `nozzle`, at y = +0.060, z along the spray (+z)
    0.180        camera optical centre, site `camera_site`, at y = +0.090, toed in 15.26 deg toward -y so that its
                 optical axis meets the nozzle axis 100 mm in front of the outlet, at (0, 0.060, 0.290)
  The nozzle outlet is 20 mm BEHIND the wiper face, so that when the pad is pressed on the plate the humidifier
  stays clear of it (20 mm less the pad squeeze and the tilt of a mis-estimated normal: 0.06 m x sin(err) off-axis);
  when spraying with the nozzle 100 mm from the plate the pad is 80 mm from it.

  Fingers: joint q = 0 is the posture closed on the tool holder (both finger links parallel to z); the knuckles
  (`ezgripper_knuckle_1/2`, 0 to 1.94 rad) open outward for q > 0 (aperture ~0.17 m at q ~ 0.47); the distal links
  (`ezgripper_tip_1/2`, 0 to 1.94 rad) are passive, sprung to straight, and curl inward for q > 0. The position
  actuators `ezgripper_act_1/2` therefore hold the tool at their default ctrl = 0.

  The pad: a sponge in a rigid holder, on a stiff backing slide `wiper_pad_slide` (20 kN/m), its face a bed of 3 x 4
  sprung sphere tufts `wiper_tuft_1..12` (r 6.67 mm, 185.2 N/m each along z): 2.0 N/mm pressed flat (5 N squeeze it
  2.5 mm), a 40 x 60 mm footprint that conforms to a plate tilted against it; it cannot slip sideways. Only the
  tufts touch the plate (mildly soft, solref 0.01 1); the box `wiper_pad` is the sponge as drawn, without contact.

  Contacts: the tool geoms that can touch the plate (pad, finger links, humidifier, camera) have contype 2,
  conaffinity 1 (the environment has contype 1, conaffinity 2): they touch the plate and floor, never each other
  nor the arm. Visual geoms: group 2, no contact; collision geoms: group 3.
-->
<mujoco model="ezgripper">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="ezg">
      <joint type="hinge" limited="true"/>
      <default class="ezg_visual">
        <geom group="2" contype="0" conaffinity="0" material="ezg_black"/>
      </default>
      <default class="ezg_collision">
        <geom group="3" contype="2" conaffinity="1" condim="3" rgba="0.9 0.3 0.3 0.4"/>
      </default>
      <default class="ezg_tuft">
        <joint type="slide" axis="0 0 1" range="-0.010 0.001" stiffness="185.19" springref="0" damping="1.25"
               armature="0.002"/>
        <geom type="sphere" group="3" contype="2" conaffinity="1" condim="3" friction="0.6 0.005 0.0001"
              solref="0.01 1" solimp="0.9 0.95 0.002 0.5 2" material="ezg_sponge"/>
      </default>
      <default class="ezg_knuckle">
        <joint range="0 1.94" damping="0.05" armature="0.005"/>
      </default>
      <default class="ezg_tip">
        <joint range="0 1.94" damping="0.02" armature="0.001" stiffness="0.5" springref="0"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="ezg_black" rgba="0.12 0.12 0.13 1" specular="0.3" shininess="0.3"/>
    <material name="ezg_alu" rgba="0.70 0.71 0.73 1" specular="0.7" shininess="0.8"/>
    <material name="ezg_finger" rgba="0.20 0.20 0.22 1" specular="0.2" shininess="0.2"/>
    <material name="ezg_finger_pad" rgba="0.05 0.05 0.05 1" specular="0.05"/>
    <material name="ezg_holder" rgba="0.15 0.35 0.75 1" specular="0.3"/>
    <material name="ezg_sponge" rgba="0.95 0.80 0.20 1" specular="0.02" shininess="0.05"/>
    <material name="ezg_humidifier" rgba="0.92 0.93 0.95 1" specular="0.4" shininess="0.5"/>
    <material name="ezg_nozzle" rgba="0.55 0.75 0.85 1" specular="0.6" shininess="0.8"/>
    <material name="ezg_lens" rgba="0.02 0.02 0.05 1" specular="0.9" shininess="0.95"/>
  </asset>

  <worldbody>
    <body name="ezgripper" childclass="ezg" gravcomp="1">
      <!-- palm 0.3 kg, flange adapter 0.05 kg -->
      <inertial pos="0 0 0.045" mass="0.35" diaginertia="0.00034 0.00032 0.00038"/>
      <site name="ft_site" pos="0 0 0.005" size="0.01" group="4" rgba="1 0 1 1"/>
      <geom class="ezg_visual" type="cylinder" size="0.045 0.005" pos="0 0 0.005" material="ezg_alu"/>
      <!-- palm: 81.7 (x) x 86.5 (y) x 75 (z) mm, with rounded servo housing and side plates -->
      <geom class="ezg_visual" type="box" size="0.03 0.04325 0.0375" pos="0 0 0.0475"/>
      <geom class="ezg_visual" type="box" size="0.0035 0.040 0.036" pos="0.03735 0 0.0475" material="ezg_alu"/>
      <geom class="ezg_visual" type="box" size="0.0035 0.040 0.036" pos="-0.03735 0 0.0475" material="ezg_alu"/>
      <geom class="ezg_visual" type="cylinder" size="0.018 0.0445" pos="0 0 0.07" quat="0.70710678 0.70710678 0 0" material="ezg_alu"/>
      <geom class="ezg_collision" name="ezgripper_palm_collision" type="box" size="0.04085 0.04325 0.0375" pos="0 0 0.0475"/>

      <!-- finger 1 (+x side) -->
      <body name="ezgripper_finger_1_link_1" pos="0.03 0 0.0826" gravcomp="1">
        <inertial pos="0 0 0.026" mass="0.025" diaginertia="1.2e-5 1.1e-5 3.0e-6"/>
        <joint name="ezgripper_knuckle_1" class="ezg_knuckle" axis="0 1 0"/>
        <geom class="ezg_visual" type="cylinder" size="0.008 0.016" quat="0.70710678 0.70710678 0 0" material="ezg_alu"/>
        <geom class="ezg_visual" type="box" size="0.011 0.015 0.035" pos="0 0 0.026" material="ezg_finger"/>
        <geom class="ezg_collision" name="ezgripper_finger_1_link_1_collision" type="box" size="0.011 0.015 0.028" pos="0 0 0.033"/>
        <body name="ezgripper_finger_1_link_2" pos="0 0 0.052" gravcomp="1">
          <inertial pos="0 0 0.0255" mass="0.025" diaginertia="1.1e-5 1.0e-5 3.0e-6"/>
          <joint name="ezgripper_tip_1" class="ezg_tip" axis="0 -1 0"/>
          <geom class="ezg_visual" type="cylinder" size="0.008 0.016" quat="0.70710678 0.70710678 0 0" material="ezg_alu"/>
          <geom class="ezg_visual" type="box" size="0.011 0.015 0.0345" pos="0 0 0.0255" material="ezg_finger"/>
          <geom class="ezg_visual" type="box" size="0.002 0.014 0.025" pos="-0.0105 0 0.032" material="ezg_finger_pad"/>
          <geom class="ezg_collision" name="ezgripper_finger_1_tip_collision" type="box" size="0.011 0.015 0.0345" pos="0 0 0.0255"/>
        </body>
      </body>

      <!-- finger 2 (-x side), mirror image of finger 1 -->
      <body name="ezgripper_finger_2_link_1" pos="-0.03 0 0.0826" gravcomp="1">
        <inertial pos="0 0 0.026" mass="0.025" diaginertia="1.2e-5 1.1e-5 3.0e-6"/>
        <joint name="ezgripper_knuckle_2" class="ezg_knuckle" axis="0 -1 0"/>
        <geom class="ezg_visual" type="cylinder" size="0.008 0.016" quat="0.70710678 0.70710678 0 0" material="ezg_alu"/>
        <geom class="ezg_visual" type="box" size="0.011 0.015 0.035" pos="0 0 0.026" material="ezg_finger"/>
        <geom class="ezg_collision" name="ezgripper_finger_2_link_1_collision" type="box" size="0.011 0.015 0.028" pos="0 0 0.033"/>
        <body name="ezgripper_finger_2_link_2" pos="0 0 0.052" gravcomp="1">
          <inertial pos="0 0 0.0255" mass="0.025" diaginertia="1.1e-5 1.0e-5 3.0e-6"/>
          <joint name="ezgripper_tip_2" class="ezg_tip" axis="0 1 0"/>
          <geom class="ezg_visual" type="cylinder" size="0.008 0.016" quat="0.70710678 0.70710678 0 0" material="ezg_alu"/>
          <geom class="ezg_visual" type="box" size="0.011 0.015 0.0345" pos="0 0 0.0255" material="ezg_finger"/>
          <geom class="ezg_visual" type="box" size="0.002 0.014 0.025" pos="0.0105 0 0.032" material="ezg_finger_pad"/>
          <geom class="ezg_collision" name="ezgripper_finger_2_tip_collision" type="box" size="0.011 0.015 0.0345" pos="0 0 0.0255"/>
        </body>
      </body>

      <!-- the wiping tool: a rigid holder block clamped by the distal finger links, carrying the sprung sponge -->
      <body name="wiper_tool" pos="0 0 0" gravcomp="1">
        <inertial pos="0 0 0.155" mass="0.03" diaginertia="1.2e-5 1.0e-5 6e-6"/>
        <geom class="ezg_visual" type="box" size="0.019 0.015 0.03" pos="0 0 0.155" material="ezg_holder"/>
        <geom class="ezg_visual" type="box" size="0.021 0.031 0.003" pos="0 0 0.182" material="ezg_holder"/>
        <!-- centre of the sponge's contact face, z out of the face (rigid on the flange: the unsqueezed face) -->
        <site name="wiper" pos="0 0 0.210" size="0.006" group="4" rgba="0 1 0 1"/>
        <body name="wiper_pad_body" pos="0 0 0.1975" gravcomp="1">
          <inertial pos="0 0 0" mass="0.006" diaginertia="2.5e-6 1.2e-6 3e-6"/>
          <joint name="wiper_pad_slide" type="slide" axis="0 0 1" range="-0.004 0.001" stiffness="20000"
                 springref="0" damping="15" armature="0.05"/>
          <!-- the sponge as drawn and as the ink layer sizes it: no contact of its own (the tufts touch) -->
          <geom name="wiper_pad" type="box" size="0.02 0.03 0.0125" group="3" contype="0" conaffinity="0"
                material="ezg_sponge"/>
          <geom class="ezg_visual" type="box" size="0.02 0.03 0.0115" pos="0 0 -0.001" material="ezg_sponge"/>
          <body name="wiper_tuft_1" pos="-0.01333 -0.0225 0.00583" gravcomp="1">
            <inertial pos="0 0 0" mass="0.0005" diaginertia="1e-8 1e-8 1e-8"/>
            <joint name="wiper_tuft_1_slide" class="ezg_tuft"/>
            <geom name="wiper_tuft_1" class="ezg_tuft" size="0.00667"/>
          </body>
          <body name="wiper_tuft_2" pos="0.00000 -0.0225 0.00583" gravcomp="1">
            <inertial pos="0 0 0" mass="0.0005" diaginertia="1e-8 1e-8 1e-8"/>
            <joint name="wiper_tuft_2_slide" class="ezg_tuft"/>
            <geom name="wiper_tuft_2" class="ezg_tuft" size="0.00667"/>
          </body>
          <body name="wiper_tuft_3" pos="0.01333 -0.0225 0.00583" gravcomp="1">
            <inertial pos="0 0 0" mass="0.0005" diaginertia="1e-8 1e-8 1e-8"/>
            <joint name="wiper_tuft_3_slide" class="ezg_tuft"/>
            <geom name="wiper_tuft_3" class="ezg_tuft" size="0.00667"/>
          </body>
          <body name="wiper_tuft_4" pos="-0.01333 -0.0075 0.00583" gravcomp="1">
            <inertial pos="0 0 0" mass="0.0005" diaginertia="1e-8 1e-8 1e-8"/>
            <joint name="wiper_tuft_4_slide" class="ezg_tuft"/>
            <geom name="wiper_tuft_4" class="ezg_tuft" size="0.00667"/>
          </body>
          <body name="wiper_tuft_5" pos="0.00000 -0.0075 0.00583" gravcomp="1">
            <inertial pos="0 0 0" mass="0.0005" diaginertia="1e-8 1e-8 1e-8"/>
            <joint name="wiper_tuft_5_slide" class="ezg_tuft"/>
            <geom name="wiper_tuft_5" class="ezg_tuft" size="0.00667"/>
          </body>
          <body name="wiper_tuft_6" pos="0.01333 -0.0075 0.00583" gravcomp="1">
            <inertial pos="0 0 0" mass="0.0005" diaginertia="1e-8 1e-8 1e-8"/>
            <joint name="wiper_tuft_6_slide" class="ezg_tuft"/>
            <geom name="wiper_tuft_6" class="ezg_tuft" size="0.00667"/>
          </body>
          <body name="wiper_tuft_7" pos="-0.01333 0.0075 0.00583" gravcomp="1">
            <inertial pos="0 0 0" mass="0.0005" diaginertia="1e-8 1e-8 1e-8"/>
            <joint name="wiper_tuft_7_slide" class="ezg_tuft"/>
            <geom name="wiper_tuft_7" class="ezg_tuft" size="0.00667"/>
          </body>
          <body name="wiper_tuft_8" pos="0.00000 0.0075 0.00583" gravcomp="1">
            <inertial pos="0 0 0" mass="0.0005" diaginertia="1e-8 1e-8 1e-8"/>
            <joint name="wiper_tuft_8_slide" class="ezg_tuft"/>
            <geom name="wiper_tuft_8" class="ezg_tuft" size="0.00667"/>
          </body>
          <body name="wiper_tuft_9" pos="0.01333 0.0075 0.00583" gravcomp="1">
            <inertial pos="0 0 0" mass="0.0005" diaginertia="1e-8 1e-8 1e-8"/>
            <joint name="wiper_tuft_9_slide" class="ezg_tuft"/>
            <geom name="wiper_tuft_9" class="ezg_tuft" size="0.00667"/>
          </body>
          <body name="wiper_tuft_10" pos="-0.01333 0.0225 0.00583" gravcomp="1">
            <inertial pos="0 0 0" mass="0.0005" diaginertia="1e-8 1e-8 1e-8"/>
            <joint name="wiper_tuft_10_slide" class="ezg_tuft"/>
            <geom name="wiper_tuft_10" class="ezg_tuft" size="0.00667"/>
          </body>
          <body name="wiper_tuft_11" pos="0.00000 0.0225 0.00583" gravcomp="1">
            <inertial pos="0 0 0" mass="0.0005" diaginertia="1e-8 1e-8 1e-8"/>
            <joint name="wiper_tuft_11_slide" class="ezg_tuft"/>
            <geom name="wiper_tuft_11" class="ezg_tuft" size="0.00667"/>
          </body>
          <body name="wiper_tuft_12" pos="0.01333 0.0225 0.00583" gravcomp="1">
            <inertial pos="0 0 0" mass="0.0005" diaginertia="1e-8 1e-8 1e-8"/>
            <joint name="wiper_tuft_12_slide" class="ezg_tuft"/>
            <geom name="wiper_tuft_12" class="ezg_tuft" size="0.00667"/>
          </body>
        </body>
      </body>

      <!-- ultrasonic humidifier: a 25 mm cylinder on a bracket below the palm (+y), donut nozzle at its outlet -->
      <body name="ezgripper_humidifier" pos="0 0.06 0" gravcomp="1">
        <inertial pos="0 0 0.14" mass="0.04" diaginertia="2.0e-5 2.0e-5 3e-6"/>
        <geom class="ezg_visual" type="box" size="0.012 0.0025 0.055" pos="0 -0.0145 0.085" material="ezg_alu"/>
        <geom class="ezg_visual" type="box" size="0.012 0.006 0.004" pos="0 -0.0105 0.104" material="ezg_alu"/>
        <geom class="ezg_visual" type="box" size="0.012 0.006 0.004" pos="0 -0.0105 0.165" material="ezg_alu"/>
        <geom class="ezg_visual" type="cylinder" size="0.0125 0.0385" pos="0 0 0.1435" material="ezg_humidifier"/>
        <geom class="ezg_visual" type="cylinder" size="0.0128 0.004" pos="0 0 0.11" material="ezg_black"/>
        <geom class="ezg_visual" type="cylinder" size="0.0105 0.002" pos="0 0 0.184" material="ezg_nozzle"/>
        <!-- the donut: eight capsules on a ring of radius 8 mm -->
        <geom class="ezg_visual" type="capsule" size="0.0025" fromto="0.008 0 0.1875 0.00565685 0.00565685 0.1875" material="ezg_nozzle"/>
        <geom class="ezg_visual" type="capsule" size="0.0025" fromto="0.00565685 0.00565685 0.1875 0 0.008 0.1875" material="ezg_nozzle"/>
        <geom class="ezg_visual" type="capsule" size="0.0025" fromto="0 0.008 0.1875 -0.00565685 0.00565685 0.1875" material="ezg_nozzle"/>
        <geom class="ezg_visual" type="capsule" size="0.0025" fromto="-0.00565685 0.00565685 0.1875 -0.008 0 0.1875" material="ezg_nozzle"/>
        <geom class="ezg_visual" type="capsule" size="0.0025" fromto="-0.008 0 0.1875 -0.00565685 -0.00565685 0.1875" material="ezg_nozzle"/>
        <geom class="ezg_visual" type="capsule" size="0.0025" fromto="-0.00565685 -0.00565685 0.1875 0 -0.008 0.1875" material="ezg_nozzle"/>
        <geom class="ezg_visual" type="capsule" size="0.0025" fromto="0 -0.008 0.1875 0.00565685 -0.00565685 0.1875" material="ezg_nozzle"/>
        <geom class="ezg_visual" type="capsule" size="0.0025" fromto="0.00565685 -0.00565685 0.1875 0.008 0 0.1875" material="ezg_nozzle"/>
        <!-- camera bracket, from the humidifier bracket to the camera housing -->
        <geom class="ezg_visual" type="box" size="0.012 0.003 0.04" pos="0 0.0165 0.135" material="ezg_alu"/>
        <geom class="ezg_visual" type="box" size="0.012 0.0155 0.003" pos="0 0.001 0.098" material="ezg_alu"/>
        <geom class="ezg_collision" name="ezgripper_humidifier_collision" type="cylinder" size="0.0125 0.0425" pos="0 0 0.1475"/>
        <!-- outlet, z along the spray -->
        <site name="nozzle" pos="0 0 0.190" size="0.004" group="4" rgba="0 0.6 1 1"/>
      </body>

      <!-- RGB camera below the humidifier (+y), toed in 15.26 deg toward -y: optical axis through (0, 0.06, 0.29) -->
      <body name="ezgripper_camera_mount" pos="0 0.09 0.18" quat="0.99115181 0.13273315 0 0" gravcomp="1">
        <inertial pos="0 0 -0.012" mass="0.03" diaginertia="4e-6 4e-6 4e-6"/>
        <geom class="ezg_visual" type="box" size="0.018 0.011 0.011" pos="0 0 -0.013"/>
        <geom class="ezg_visual" type="cylinder" size="0.0065 0.002" pos="0 0 -0.001" material="ezg_lens"/>
        <geom class="ezg_collision" name="ezgripper_camera_collision" type="box" size="0.018 0.011 0.012" pos="0 0 -0.012"/>
        <!-- CV convention: z forward (optical axis), x right, y down -->
        <site name="camera_site" pos="0 0 0" size="0.004" group="4" rgba="1 0 0 1"/>
        <!-- MuJoCo camera: looks along its -z with +y up, i.e. camera_site rotated by diag(1, -1, -1) -->
        <camera name="gripper_camera" pos="0 0 0" quat="0 1 0 0" fovy="43.3"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="ezgripper_act_1" joint="ezgripper_knuckle_1" kp="5" kv="0.3" ctrlrange="0 1.94" forcerange="-6 6"/>
    <position name="ezgripper_act_2" joint="ezgripper_knuckle_2" kp="5" kv="0.3" ctrlrange="0 1.94" forcerange="-6 6"/>
  </actuator>

  <sensor>
    <!-- ground truth only: the wrench between the flange (link 7) and the gripper, in ft_site's frame -->
    <force name="wrist_force" site="ft_site"/>
    <torque name="wrist_torque" site="ft_site"/>
  </sensor>
</mujoco>

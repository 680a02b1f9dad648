<!--
  The automatic rotating stage holding the 300 x 300 x 3 mm plate, with the background wall and the overview camera.
  Authored for wiper_sim. Attach it at world_T_stage (default: position (0.75, 0, 0.55), a 180 deg turn about z).

  Frames (docs/CONTRACTS.md):
    stage_base      = the STAGE frame: origin at the plate's front-face centre at azimuth = elevation = 0,
                      x toward the robot (the initial normal), z up, y = z cross x. The floor is 0.55 m below.
    stage_azimuth   hinge `stage_azimuth` about stage z through the origin, +-60 deg; positive turns the normal
                    toward stage +y.
    stage_elevation hinge `stage_elevation` about the plate's horizontal axis through the origin (axis -y of the
                    azimuth frame), +-30 deg; positive tilts the normal up.
                    So the normal is N = (cos el cos az, cos el sin az, sin el) in the stage frame.
    plate           = the PLATE frame: z = outward normal, x = the plate's horizontal edge (right as seen from the
                    robot), y = up; origin on the front face. `plate_face` is a box whose +Z face lies on z = 0.
  The holder is a perimeter frame with corner clamps, on pivots at its sides: nothing behind the plate's face
  (a glass plate shows the wall through it).

  Contacts: plate_face and background_wall have contype 1, conaffinity 2 (the tool has 2 / 1, the arm 4 / 1); the
  stage's other geoms are visual only (group 2).
-->
<mujoco model="stage">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="stage">
      <joint type="hinge" limited="true" damping="5" armature="0.5"/>
      <default class="stage_visual">
        <geom group="2" contype="0" conaffinity="0" material="stage_dark"/>
      </default>
      <default class="stage_env">
        <geom group="3" contype="1" conaffinity="2" condim="3"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="plate_mirror" rgba="0.80 0.82 0.85 1" reflectance="0.9" specular="1" shininess="1"/>
    <material name="wall_material" rgba="0.55 0.55 0.54 1" specular="0.05" shininess="0.1"/>
    <material name="stage_dark" rgba="0.18 0.18 0.19 1" specular="0.4" shininess="0.5"/>
    <material name="stage_alu" rgba="0.66 0.67 0.70 1" specular="0.7" shininess="0.7"/>
    <material name="stage_black" rgba="0.05 0.05 0.05 1" specular="0.2"/>
  </asset>

  <worldbody>
    <body name="stage_base" childclass="stage">
      <!-- tripod and post, on the floor 0.55 m below the stage origin (load_cell_spec refits them to the height) -->
      <geom name="stage_leg_1" class="stage_visual" type="capsule" size="0.012" fromto="0 0 -0.47 0.16 0.277128 -0.54"/>
      <geom name="stage_leg_2" class="stage_visual" type="capsule" size="0.012" fromto="0 0 -0.47 -0.32 0 -0.54"/>
      <geom name="stage_leg_3" class="stage_visual" type="capsule" size="0.012" fromto="0 0 -0.47 0.16 -0.277128 -0.54"/>
      <geom name="stage_foot_1" class="stage_visual" type="cylinder" size="0.02 0.006" pos="0.16 0.277128 -0.544" material="stage_black"/>
      <geom name="stage_foot_2" class="stage_visual" type="cylinder" size="0.02 0.006" pos="-0.32 0 -0.544" material="stage_black"/>
      <geom name="stage_foot_3" class="stage_visual" type="cylinder" size="0.02 0.006" pos="0.16 -0.277128 -0.544" material="stage_black"/>
      <geom name="stage_hub" class="stage_visual" type="cylinder" size="0.035 0.02" pos="0 0 -0.47"/>
      <geom name="stage_post" class="stage_visual" type="cylinder" size="0.022 0.09" pos="0 0 -0.38" material="stage_alu"/>
      <!-- azimuth drive housing -->
      <geom class="stage_visual" type="cylinder" size="0.065 0.02" pos="0 0 -0.29"/>
      <geom class="stage_visual" type="box" size="0.03 0.04 0.02" pos="-0.08 0 -0.29"/>

      <!-- background wall, 1.2 m wide x 1.0 m tall x 20 mm, standing on the floor, its +Z face toward the robot
           0.3 m behind the plate; geom frame like the plate's (x right as seen from the robot, y up, z toward the
           robot). load_cell_spec makes it max(1.0, h + 0.45) m tall for a plate centre h above the floor. -->
      <geom name="background_wall" class="stage_env" type="box" size="0.6 0.5 0.01" pos="-0.31 0 -0.05"
            xyaxes="0 1 0 0 0 1" material="wall_material" group="2"/>

      <!-- overview of the cell from the side-front: world (0.3, -1.4, 1.2) at the default world_T_stage,
           looking at world (0.4, 0, 0.6) -->
      <camera name="overview_camera" pos="0.45 1.4 0.65" fovy="50"
              xyaxes="-0.99746 0.07125 0 -0.02801 -0.39207 0.91951"/>

      <body name="stage_azimuth" gravcomp="1">
        <inertial pos="-0.015 0 -0.15" mass="1.5" diaginertia="0.03 0.012 0.025"/>
        <joint name="stage_azimuth" axis="0 0 1" range="-1.0471975512 1.0471975512"/>
        <geom class="stage_visual" type="cylinder" size="0.06 0.008" pos="0 0 -0.262" material="stage_alu"/>
        <geom class="stage_visual" type="cylinder" size="0.02 0.02" pos="0 0 -0.235"/>
        <!-- fork: bottom bar and two arms up to the elevation pivots, behind the plate's face -->
        <geom class="stage_visual" type="box" size="0.02 0.2 0.012" pos="-0.015 0 -0.212"/>
        <geom class="stage_visual" type="box" size="0.02 0.01 0.111" pos="-0.015 0.19 -0.1"/>
        <geom class="stage_visual" type="box" size="0.02 0.01 0.111" pos="-0.015 -0.19 -0.1"/>
        <!-- elevation drive on the +y arm -->
        <geom class="stage_visual" type="cylinder" size="0.028 0.022" pos="0 0.222 0" quat="0.70710678 0.70710678 0 0"/>
        <geom class="stage_visual" type="cylinder" size="0.016 0.01" pos="0 -0.205 0" quat="0.70710678 0.70710678 0 0" material="stage_alu"/>

        <body name="stage_elevation" gravcomp="1">
          <inertial pos="-0.006 0 0" mass="0.6" diaginertia="0.009 0.0045 0.0045"/>
          <joint name="stage_elevation" axis="0 -1 0" range="-0.5235987756 0.5235987756"/>
          <!-- pivots -->
          <geom class="stage_visual" type="cylinder" size="0.012 0.0125" pos="0 0.1675 0" quat="0.70710678 0.70710678 0 0" material="stage_alu"/>
          <geom class="stage_visual" type="cylinder" size="0.012 0.0125" pos="0 -0.1675 0" quat="0.70710678 0.70710678 0 0" material="stage_alu"/>
          <!-- holder: perimeter frame (x from -0.016 to 0, flush with the plate's face) -->
          <geom class="stage_visual" type="box" size="0.008 0.163 0.006" pos="-0.008 0 0.157"/>
          <geom class="stage_visual" type="box" size="0.008 0.163 0.006" pos="-0.008 0 -0.157"/>
          <geom class="stage_visual" type="box" size="0.008 0.006 0.151" pos="-0.008 0.157 0"/>
          <geom class="stage_visual" type="box" size="0.008 0.006 0.151" pos="-0.008 -0.157 0"/>
          <!-- backing lips behind the plate's edges -->
          <geom class="stage_visual" type="box" size="0.0045 0.151 0.004" pos="-0.0075 0 0.147"/>
          <geom class="stage_visual" type="box" size="0.0045 0.151 0.004" pos="-0.0075 0 -0.147"/>
          <!-- corner clamps, 2 mm proud of the face, 8 mm over the plate -->
          <geom class="stage_visual" type="box" size="0.001 0.012 0.012" pos="0.001 0.151 0.151" material="stage_alu"/>
          <geom class="stage_visual" type="box" size="0.001 0.012 0.012" pos="0.001 -0.151 0.151" material="stage_alu"/>
          <geom class="stage_visual" type="box" size="0.001 0.012 0.012" pos="0.001 0.151 -0.151" material="stage_alu"/>
          <geom class="stage_visual" type="box" size="0.001 0.012 0.012" pos="0.001 -0.151 -0.151" material="stage_alu"/>

          <!-- the plate frame: x = stage y (right as seen from the robot), y = stage z (up), z = stage x (normal) -->
          <body name="plate" xyaxes="0 1 0 0 0 1" gravcomp="1">
            <inertial pos="0 0 -0.0015" mass="0.68" diaginertia="0.0051 0.0051 0.0102"/>
            <geom name="plate_face" class="stage_env" type="box" size="0.15 0.15 0.0015" pos="0 0 -0.0015"
                  material="plate_mirror" group="2" friction="0.6 0.005 0.0001"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- stiff position servos: 5000 N m/rad holds the plate within 0.5 mrad under a 15 N push at its edge -->
  <actuator>
    <position name="stage_azimuth_act" joint="stage_azimuth" kp="5000" kv="120" ctrlrange="-1.0471975512 1.0471975512"/>
    <position name="stage_elevation_act" joint="stage_elevation" kp="5000" kv="110" ctrlrange="-0.5235987756 0.5235987756"/>
  </actuator>
</mujoco>

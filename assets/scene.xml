<!--
  The base world of the wiper cell: options, visual settings, floor and lights. It includes nothing:
  wiper_sim.sim.assets.load_cell_spec() assembles the cell with MjSpec (iiwa14.xml at the world origin,
  ezgripper.xml at the iiwa's `flange` site, stage.xml at world_T_stage).

  Contacts: the floor has contype 1, conaffinity 2 like the plate (environment); see iiwa14.xml and ezgripper.xml.
  Rendering: the key light casts shadows (used by the quality profile; the fast profile sets
  <quality shadowsize="0"/> and offsamples 0). The floor is not reflective: the plate must be the scene's first
  reflective geom.
-->
<mujoco model="wiper_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <visual>
    <global offwidth="1920" offheight="1080" azimuth="-60" elevation="-20"/>
    <quality shadowsize="4096" offsamples="4"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.35 0.35 0.35" specular="0.1 0.1 0.1"/>
    <map znear="0.01" zfar="50"/>
  </visual>

  <asset>
    <texture name="floor_texture" type="2d" builtin="checker" rgb1="0.52 0.53 0.55" rgb2="0.44 0.45 0.47"
             width="512" height="512"/>
    <material name="floor_material" texture="floor_texture" texrepeat="10 10" texuniform="true" reflectance="0"/>
    <texture name="sky_texture" type="skybox" builtin="gradient" rgb1="0.85 0.87 0.9" rgb2="0.55 0.58 0.62"
             width="256" height="256"/>
  </asset>

  <worldbody>
    <light name="key_light" pos="0.6 -1.2 2.6" dir="-0.05 0.45 -0.9" directional="false" castshadow="true"
           diffuse="0.75 0.75 0.72" specular="0.3 0.3 0.3" cutoff="60" exponent="2"/>
    <light name="fill_light" pos="-1.0 1.5 2.2" dir="0.45 -0.6 -0.65" directional="true" castshadow="false"
           diffuse="0.35 0.36 0.38" specular="0.05 0.05 0.05"/>
    <geom name="floor" type="plane" size="4 4 0.05" material="floor_material" contype="1" conaffinity="2"
          group="0" condim="3"/>
  </worldbody>
</mujoco>

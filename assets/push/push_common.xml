<!-- Shared parts of the push scenes: options, default classes, table, kinematic finger, actuators.
     Included by scene_<object>.xml. Units: m, kg, s. World frame: z up, table top at z = 0.4. -->
<mujoco model="push_common">
  <!-- 1/600 s physics step; the env steps 20 of them per 1/30 s tracker frame. -->
  <option timestep="0.0016666666666666668" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="2048"/>
  </visual>

  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="2" density="0"/>
    </default>
    <!-- Collision bits: table 1, finger 2, object 3 (= 1|2), so the finger never touches the
         table but both touch the object. -->
    <default class="table_collision">
      <geom contype="1" conaffinity="1" group="3" friction="0.3 0.005 0.0001"/>
    </default>
    <default class="finger_collision">
      <geom contype="2" conaffinity="2" group="3" friction="0.3 0.005 0.0001"/>
    </default>
    <!-- solref 5 ms (MuJoCo's default is 20 ms): stiffer contacts, so a finger pressing down on
         an object sinks it < 1 mm into the table instead of several mm. -->
    <default class="object_collision">
      <geom contype="3" conaffinity="3" group="3" condim="6" solref="0.005 1"/>
    </default>
    <default class="finger_slide">
      <joint type="slide" limited="false" damping="0" armature="0"/>
    </default>
    <!-- intvelocity: ctrl is the finger velocity (m/s); the actuator integrates it into a position
         target that a stiff servo tracks, so a constant ctrl over the 20 substeps gives a
         straight constant-speed motion (the finger is driven kinematically, up to a lag of
         v * kv / kp = 0.15 mm at 3 cm/s). -->
    <default class="finger_servo">
      <intvelocity kp="20000" kv="100" actrange="-2 2" ctrlrange="-1 1"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.45 0.35" rgb2="0.5 0.4 0.3"
             width="512" height="512"/>
    <material name="table" texture="grid" texrepeat="8 8" reflectance="0.05"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.4 0.5 0.6" rgb2="0.1 0.1 0.15"
             width="256" height="256"/>
    <material name="finger" rgba="0.75 0.2 0.2 1"/>
    <material name="object" rgba="0.85 0.85 0.9 1"/>
  </asset>

  <worldbody>
    <light name="top" pos="0 0 2.0" dir="0 0 -1" directional="true" diffuse="0.7 0.7 0.7"/>
    <geom name="floor" type="plane" size="3 3 0.1" rgba="0.25 0.25 0.28 1" class="table_collision"/>
    <body name="table" pos="0 0 0.2">
      <geom name="table_collision" type="box" size="0.5 0.5 0.2" class="table_collision"/>
      <geom name="table_visual" type="box" size="0.5 0.5 0.2" class="visual" material="table"/>
      <site name="table_top" pos="0 0 0.2" size="0.005"/>
    </body>
    <!-- Camera of the simulated monocular tracker (looks at the table centre). -->
    <camera name="tracker" pos="0 -0.9 1.0" xyaxes="1 0 0 0 0.55 0.835" fovy="45"/>
    <!-- Spherical finger, radius 1 cm. qpos of the three slides is its world position. -->
    <body name="finger" pos="0 0 0" gravcomp="1">
      <joint name="finger_x" class="finger_slide" axis="1 0 0"/>
      <joint name="finger_y" class="finger_slide" axis="0 1 0"/>
      <joint name="finger_z" class="finger_slide" axis="0 0 1"/>
      <geom name="finger_collision" type="sphere" size="0.01" mass="0.3" class="finger_collision"/>
      <geom name="finger_visual" type="sphere" size="0.01" class="visual" material="finger"/>
    </body>
  </worldbody>

  <actuator>
    <!-- actrange bounds the finger's workspace (world frame, m): over the table, up to 35 cm. -->
    <intvelocity name="finger_vx" joint="finger_x" class="finger_servo" actrange="-0.6 0.6"/>
    <intvelocity name="finger_vy" joint="finger_y" class="finger_servo" actrange="-0.6 0.6"/>
    <intvelocity name="finger_vz" joint="finger_z" class="finger_servo" actrange="0.4 0.75"/>
  </actuator>
</mujoco>

<!-- The handover world without robot, object and the person's hand geometry, which
     kopt_gym.envs.handover.scene adds with MjSpec (the Franka Panda comes from the installed
     gymnasium-robotics package, the object from objects/<name>.xml).
     Units: m, kg, s. World frame: z up, x from the robot base towards the person; the robot base
     stands on the table top (z = 0.75 m) at the origin of x and y.
     Geom groups: 0 room and table, 1 object and person (both seen by the depth scanner),
     2 robot visuals, 3 robot collision meshes. -->
<mujoco model="handover">
  <!-- 1/480 s physics step; the env steps 16 of them per 1/30 s control step. -->
  <option timestep="0.0020833333333333333" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="2048"/>
  </visual>

  <default>
    <default class="room">
      <geom contype="1" conaffinity="1" group="0" friction="0.6 0.005 0.0001"/>
    </default>
    <!-- The person's hand and forearm: a mocap body, so it collides with the robot but is not
         pushed by it. -->
    <default class="person">
      <geom contype="1" conaffinity="1" group="1" rgba="0.87 0.7 0.58 1" density="0"/>
    </default>
  </default>

  <asset>
    <texture name="wood" type="2d" builtin="checker" rgb1="0.62 0.5 0.38" rgb2="0.58 0.46 0.34"
             width="512" height="512"/>
    <material name="table" texture="wood" texrepeat="6 6" reflectance="0.05"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.4 0.5 0.6" rgb2="0.1 0.1 0.15"
             width="256" height="256"/>
  </asset>

  <worldbody>
    <light name="top" pos="0.3 0 2.5" dir="0 0 -1" directional="true" diffuse="0.7 0.7 0.7"/>
    <light name="side" pos="-0.5 -1.0 2.0" dir="0.4 0.5 -0.8" diffuse="0.3 0.3 0.3"/>
    <geom name="floor" type="plane" size="3 3 0.1" rgba="0.25 0.25 0.28 1" class="room"/>
    <!-- 1.1 x 1.0 m table, top at z = 0.75; the robot base sits near its -x edge. -->
    <geom name="table" type="box" size="0.55 0.5 0.375" pos="0.3 0 0.375" material="table"
          class="room"/>
    <site name="robot_base" pos="0 0 0.75" size="0.01" group="4"/>
    <!-- The tracker's camera ("track camera", sec. 2.1), beside the person, looking at the
         handover region. -->
    <camera name="track_camera" pos="1.15 -0.75 1.45" xyaxes="0.6 0.8 0 -0.3 0.225 0.927"
            fovy="45"/>
    <camera name="overview" pos="0.55 -1.35 1.45" xyaxes="1 0 0 0 0.45 0.89" fovy="45"/>
    <body name="person_hand" mocap="true" pos="0.55 0 0.95"/>
  </worldbody>
</mujoco>

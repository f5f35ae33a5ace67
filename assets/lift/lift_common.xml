<!-- Shared parts of the lift scenes: options, default classes, table, cameras and the three-finger
     hand. Included by scene_<object>.xml. Units: m, kg, s. World frame: z up, table top at
     z = 0.4 m (as the push scenes).

     The hand (our own, see kopt_gym/envs/lift/hand.py for why): a free palm (the wrist, pulled
     along the reference trajectory by a mocap target through a stiff weld) with three
     single-link fingers on hinges whose axes run along the palm's x axis. The thumb hangs from the palm's -y edge at x = 0 and closes
     towards +y; the first and middle fingers hang from the +y edge at x = +-0.02 m and close
     towards -y: a three-point force-closure grasp across the object's width. Each finger is one
     capsule (8 cm long, r = 9 mm) driven by a position servo whose torque is limited, so once the
     finger touches the object it squeezes with a constant force (thumb 9.4 N, fingers 4.7 N each
     at the tip), whatever the object's width. -->
<mujoco model="lift_common">
  <compiler angle="radian"/>
  <!-- 1/600 s physics step; the env steps 20 of them per 1/30 s frame. Elliptic cones with
       impratio 10 keep a squeezed object from creeping in the grasp. -->
  <option timestep="0.0016666666666666668" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="2048"/>
  </visual>

  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="2" density="0"/>
    </default>
    <!-- Collision bits: table 1, hand 2 (conaffinity 0: the hand touches neither the table nor
         itself), object 3 (= 1|2): both touch the object. MuJoCo takes the larger friction of
         two geoms in contact, so hand and table (0.3, 0.5) are below every object's: the
         object's own friction (randomised by the env) decides how well it is held. -->
    <default class="table_collision">
      <geom contype="1" conaffinity="1" group="3" friction="0.5 0.005 0.0001"/>
    </default>
    <default class="hand_collision">
      <geom contype="2" conaffinity="0" group="3" condim="4" friction="0.3 0.01 0.0001"/>
    </default>
    <!-- solref 5 ms (MuJoCo's default is 20 ms): stiff contacts, so the squeeze sinks a finger
         well under a millimetre into the object. -->
    <default class="object_collision">
      <geom contype="3" conaffinity="3" group="3" condim="4" solref="0.005 1"/>
    </default>
    <default class="finger">
      <joint type="hinge" axis="1 0 0" range="-0.45 0.9" damping="0.02" armature="0.001"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.08" size="0.009" mass="0.03"/>
    </default>
    <!-- Position servos; forcerange caps the torque, i.e. the squeeze force at the tip. -->
    <default class="finger_servo">
      <position kp="4" kv="0.05" ctrlrange="-0.45 0.9" forcerange="-0.375 0.375"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.45 0.35" rgb2="0.5 0.4 0.3"
             width="512" height="512"/>
    <material name="table" texture="grid" texrepeat="8 8" reflectance="0.05"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.4 0.5 0.6" rgb2="0.1 0.1 0.15"
             width="256" height="256"/>
    <material name="hand" rgba="0.75 0.2 0.2 1"/>
    <material name="palm" rgba="0.35 0.35 0.4 1"/>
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
    <!-- Camera of the simulated tracker (its optical axis sets the tracker's depth axis). -->
    <camera name="tracker" pos="0 -0.9 1.0" xyaxes="1 0 0 0 0.55 0.835" fovy="45"/>
    <camera name="side" pos="0.55 -0.45 0.65" xyaxes="0.63 0.77 0 -0.3 0.25 0.92" fovy="45"/>

    <!-- The wrist target: a mocap body (world pose set by the env every 5 physics steps) that
         pulls the palm along through a stiff weld. The palm itself is a free body, so the
         fingers have real velocities: friction, a velocity-level constraint in MuJoCo, holds the
         object only if the solver sees the fingers move (a teleported mocap hand has none). -->
    <body name="wrist" mocap="true" pos="0 0 0.7">
      <geom name="wrist_visual" type="sphere" size="0.004" class="visual" rgba="0.9 0.9 0.2 0.5"/>
    </body>
    <body name="palm" pos="0 0 0.7" gravcomp="1">
      <freejoint name="palm_free"/>
      <geom name="palm_collision" type="box" size="0.04 0.045 0.008" mass="0.4" class="hand_collision"/>
      <geom name="palm_visual" type="box" size="0.04 0.045 0.008" class="visual" material="palm"/>
      <body name="thumb" pos="0 -0.045 -0.008" gravcomp="1">
        <joint name="thumb_joint" class="finger"/>
        <geom name="thumb_collision" class="finger" contype="2" conaffinity="0" group="3"
              condim="4" friction="0.3 0.01 0.0001"/>
        <geom name="thumb_visual" class="visual" type="capsule" fromto="0 0 0 0 0 -0.08"
              size="0.009" material="hand"/>
      </body>
      <body name="first" pos="0.02 0.045 -0.008" gravcomp="1">
        <joint name="first_joint" class="finger" axis="-1 0 0"/>
        <geom name="first_collision" class="finger" contype="2" conaffinity="0" group="3"
              condim="4" friction="0.3 0.01 0.0001"/>
        <geom name="first_visual" class="visual" type="capsule" fromto="0 0 0 0 0 -0.08"
              size="0.009" material="hand"/>
      </body>
      <body name="middle" pos="-0.02 0.045 -0.008" gravcomp="1">
        <joint name="middle_joint" class="finger" axis="-1 0 0"/>
        <geom name="middle_collision" class="finger" contype="2" conaffinity="0" group="3"
              condim="4" friction="0.3 0.01 0.0001"/>
        <geom name="middle_visual" class="visual" type="capsule" fromto="0 0 0 0 0 -0.08"
              size="0.009" material="hand"/>
      </body>
    </body>
  </worldbody>

  <equality>
    <weld name="wrist_weld" body1="wrist" body2="palm" solref="0.005 1"/>
  </equality>

  <actuator>
    <!-- The thumb opposes two fingers: twice their torque, so the three tip forces balance. -->
    <position name="thumb_servo" joint="thumb_joint" class="finger_servo" forcerange="-0.75 0.75"/>
    <position name="first_servo" joint="first_joint" class="finger_servo"/>
    <position name="middle_servo" joint="middle_joint" class="finger_servo"/>
  </actuator>
</mujoco>

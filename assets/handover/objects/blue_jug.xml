<!-- blue_jug: a plastic jug, body d = 5.6 cm, 14 cm tall, with a loop handle on its +x side
     (4.8 cm out from the body's axis, 8.2 cm tall); 0.3 kg.
     Body frame: origin at the centre of the bounding box, z up (the axis the person holds it
     by: the bottom face is at z = -0.07). Units: m, kg. -->
<mujoco model="blue_jug">
  <default>
    <default class="object">
      <geom contype="1" conaffinity="1" group="1" condim="4" friction="0.9 0.01 0.0001"/>
    </default>
  </default>
  <worldbody>
    <body name="object">
      <freejoint name="object_free"/>
      <geom name="body" class="object" type="cylinder" size="0.028 0.07" pos="-0.007 0 0" mass="0.26" rgba="0.15 0.35 0.85 1"/>
      <geom name="spout" class="object" type="box" size="0.008 0.012 0.006" pos="-0.039 0 0.064" mass="0.005" rgba="0.15 0.35 0.85 1"/>
      <geom name="handle_top" class="object" type="capsule" size="0.006" fromto="0.018 0 0.045 0.041 0 0.045" mass="0.008" rgba="0.15 0.35 0.85 1"/>
      <geom name="handle_grip" class="object" type="capsule" size="0.006" fromto="0.041 0 0.045 0.041 0 -0.025" mass="0.02" rgba="0.15 0.35 0.85 1"/>
      <geom name="handle_bottom" class="object" type="capsule" size="0.006" fromto="0.041 0 -0.025 0.018 0 -0.025" mass="0.007" rgba="0.15 0.35 0.85 1"/>
    </body>
  </worldbody>
</mujoco>

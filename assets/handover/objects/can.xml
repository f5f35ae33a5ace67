<!-- can: a slim 250 ml drinks can, d = 5.3 cm, 11.5 cm tall, 0.27 kg (full).
     Body frame: origin at the centre of the bounding box, z up (the axis the person holds it
     by: the bottom face is at z = -0.0575). Units: m, kg. -->
<mujoco model="can">
  <default>
    <default class="object">
      <geom contype="1" conaffinity="1" group="1" condim="4" friction="0.9 0.01 0.0001"/>
    </default>
  </default>
  <worldbody>
    <body name="object">
      <freejoint name="object_free"/>
      <geom name="body" class="object" type="cylinder" size="0.0265 0.0545" pos="0 0 -0.003" mass="0.265" rgba="0.8 0.1 0.1 1"/>
      <geom name="rim" class="object" type="cylinder" size="0.0235 0.003" pos="0 0 0.0545" mass="0.005" rgba="0.75 0.75 0.78 1"/>
    </body>
  </worldbody>
</mujoco>

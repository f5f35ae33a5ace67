<!-- big_can: a tall food can, d = 6.0 cm, 17.5 cm tall, 0.5 kg (full).
     Body frame: origin at the centre of the bounding box, z up (the axis the person holds it
     by: the bottom face is at z = -0.0875). Units: m, kg. -->
<mujoco model="big_can">
  <default>
    <default class="object">
      <geom contype="1" conaffinity="1" group="1" condim="4" friction="0.9 0.01 0.0001"/>
    </default>
  </default>
  <worldbody>
    <body name="object">
      <freejoint name="object_free"/>
      <geom name="body" class="object" type="cylinder" size="0.03 0.0845" pos="0 0 -0.003" mass="0.49" rgba="0.8 0.8 0.82 1"/>
      <geom name="rim" class="object" type="cylinder" size="0.0285 0.003" pos="0 0 0.0845" mass="0.01" rgba="0.65 0.65 0.68 1"/>
    </body>
  </worldbody>
</mujoco>

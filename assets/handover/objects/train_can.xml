<!-- train_can (training only): a food can, d = 5.0 cm, 10 cm tall, 0.2 kg.
     Body frame: origin at the centre of the bounding box, z up (the axis the person holds it
     by: the bottom face is at z = -0.05). Units: m, kg. -->
<mujoco model="train_can">
  <default>
    <default class="object">
      <geom contype="1" conaffinity="1" group="1" condim="4" friction="0.9 0.01 0.0001"/>
    </default>
  </default>
  <worldbody>
    <body name="object">
      <freejoint name="object_free"/>
      <geom name="body" class="object" type="cylinder" size="0.025 0.05" mass="0.2" rgba="0.2 0.6 0.3 1"/>
    </body>
  </worldbody>
</mujoco>

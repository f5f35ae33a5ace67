<!-- bar: a wooden bar, 3.0 x 2.2 x 24 cm, 0.1 kg (the paper's symmetric, featureless object).
     Body frame: origin at the centre of the bounding box, z up (the axis the person holds it
     by: the bottom face is at z = -0.12). Units: m, kg. -->
<mujoco model="bar">
  <default>
    <default class="object">
      <geom contype="1" conaffinity="1" group="1" condim="4" friction="0.9 0.01 0.0001"/>
    </default>
  </default>
  <worldbody>
    <body name="object">
      <freejoint name="object_free"/>
      <geom name="bar" class="object" type="box" size="0.015 0.011 0.12" mass="0.1" rgba="0.75 0.6 0.4 1"/>
    </body>
  </worldbody>
</mujoco>

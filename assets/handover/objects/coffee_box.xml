<!-- coffee_box: a box of coffee filters, 12.5 x 5.5 x 16.5 cm, 0.2 kg.
     Body frame: origin at the centre of the bounding box, z up (the axis the person holds it
     by: the bottom face is at z = -0.0825). Units: m, kg. -->
<mujoco model="coffee_box">
  <default>
    <default class="object">
      <geom contype="1" conaffinity="1" group="1" condim="4" friction="0.9 0.01 0.0001"/>
    </default>
  </default>
  <worldbody>
    <body name="object">
      <freejoint name="object_free"/>
      <geom name="box" class="object" type="box" size="0.0625 0.0275 0.0825" mass="0.2" rgba="0.6 0.4 0.2 1"/>
    </body>
  </worldbody>
</mujoco>

<!-- wooden_block (training only): a 5 x 5 x 15 cm beech block, 0.26 kg.
     Body frame: origin at the centre of the bounding box, z up (the axis the person holds it
     by: the bottom face is at z = -0.075). Units: m, kg. -->
<mujoco model="wooden_block">
  <default>
    <default class="object">
      <geom contype="1" conaffinity="1" group="1" condim="4" friction="0.9 0.01 0.0001"/>
    </default>
  </default>
  <worldbody>
    <body name="object">
      <freejoint name="object_free"/>
      <geom name="block" class="object" type="box" size="0.025 0.025 0.075" mass="0.26" rgba="0.8 0.65 0.45 1"/>
    </body>
  </worldbody>
</mujoco>

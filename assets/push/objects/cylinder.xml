<!-- Cylinder lying on its side (it can roll): radius 3.5 cm, length 12 cm, axis along body x.
   Body frame: origin at the centre, z up at rest. Default mass 0.2 kg, friction 0.4,
   rolling resistance 0.5 mm. -->
<mujoco model="cylinder">
  <body name="object" pos="0 0 0.435">
    <freejoint name="object_free"/>
    <geom name="object_body" type="cylinder" size="0.035 0.06" euler="0 90 0" mass="0.2"
          friction="0.4 0.005 0.0005" class="object_collision"/>
    <geom name="object_body_visual" type="cylinder" size="0.035 0.06" euler="0 90 0"
          class="visual" material="object"/>
  </body>
</mujoco>

<!-- Double cylinder lying on its side: two coaxial cylinders joined, radii 4 cm and 2.5 cm, each
   6 cm long, axis along body x. Body frame: origin at the joint face centre, z up at rest
   (it rests on the large cylinder). Default mass 0.2 kg, friction 0.4. -->
<mujoco model="double_cylinder">
  <body name="object" pos="0 0 0.44">
    <freejoint name="object_free"/>
    <geom name="object_large" type="cylinder" size="0.04 0.03" pos="-0.03 0 0" euler="0 90 0"
          mass="0.14" friction="0.4 0.005 0.0005" class="object_collision"/>
    <geom name="object_small" type="cylinder" size="0.025 0.03" pos="0.03 0 0" euler="0 90 0"
          mass="0.06" friction="0.4 0.005 0.0005" class="object_collision"/>
    <geom name="object_large_visual" type="cylinder" size="0.04 0.03" pos="-0.03 0 0"
          euler="0 90 0" class="visual" material="object"/>
    <geom name="object_small_visual" type="cylinder" size="0.025 0.03" pos="0.03 0 0"
          euler="0 90 0" class="visual" material="object"/>
  </body>
</mujoco>

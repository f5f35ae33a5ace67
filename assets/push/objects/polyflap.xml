<!-- Polyflap: two 10 x 10 cm plastic plates, 4 mm thick, joined along an edge at 90 degrees (an L
   lying on one plate). Body frame: origin at the centre of the bounding box, z up at rest.
   Default mass 0.08 kg (PVC-like card), friction 0.5. -->
<mujoco model="polyflap">
  <body name="object" pos="0 0 0.45">
    <freejoint name="object_free"/>
    <geom name="object_base" type="box" size="0.05 0.05 0.002" pos="0 0 -0.048" mass="0.04"
          friction="0.5 0.005 0.0001" class="object_collision"/>
    <geom name="object_flap" type="box" size="0.002 0.05 0.05" pos="-0.048 0 0" mass="0.04"
          friction="0.5 0.005 0.0001" class="object_collision"/>
    <geom name="object_base_visual" type="box" size="0.05 0.05 0.002" pos="0 0 -0.048"
          class="visual" material="object"/>
    <geom name="object_flap_visual" type="box" size="0.002 0.05 0.05" pos="-0.048 0 0"
          class="visual" material="object"/>
  </body>
</mujoco>

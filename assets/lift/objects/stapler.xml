<!-- Stapler: base plate 15 x 4 x 1.6 cm, top arm 13.6 x 3.6 x 3.4 cm joined to the base by the
   rear hinge block, a 1 cm gap between them in front; one rigid body (the paper's stapler, base
   and top not moving relative to each other), 15 x 4 x 6 cm overall. Body frame: origin at the
   centre of the bounding box, x along the stapler, z up at rest (bottom face at z = -0.03).
   Default mass 0.25 kg (a metal-and-plastic office stapler), friction 0.8. -->
<mujoco model="stapler">
  <body name="object" pos="0 0 0.43">
    <freejoint name="object_free"/>
    <geom name="object_base" type="box" size="0.075 0.02 0.008" pos="0 0 -0.022" mass="0.12"
          friction="0.8 0.01 0.0001" class="object_collision"/>
    <geom name="object_top" type="box" size="0.068 0.018 0.017" pos="0.007 0 0.013" mass="0.1"
          friction="0.8 0.01 0.0001" class="object_collision"/>
    <geom name="object_hinge" type="box" size="0.012 0.018 0.005" pos="-0.061 0 -0.009"
          mass="0.03" friction="0.8 0.01 0.0001" class="object_collision"/>
    <geom name="object_base_visual" type="box" size="0.075 0.02 0.008" pos="0 0 -0.022"
          class="visual" rgba="0.2 0.2 0.22 1"/>
    <geom name="object_top_visual" type="box" size="0.068 0.018 0.017" pos="0.007 0 0.013"
          class="visual" rgba="0.1 0.25 0.6 1"/>
    <geom name="object_hinge_visual" type="box" size="0.012 0.018 0.005" pos="-0.061 0 -0.009"
          class="visual" rgba="0.2 0.2 0.22 1"/>
  </body>
</mujoco>

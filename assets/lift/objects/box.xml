<!-- Box: a juice carton 6 x 4.5 x 10 cm standing upright. Body frame: origin at its centre,
   z up (bottom face at z = -0.05). Default mass 0.2 kg, friction 0.6 (waxed card). -->
<mujoco model="box">
  <body name="object" pos="0 0 0.45">
    <freejoint name="object_free"/>
    <geom name="object_body" type="box" size="0.03 0.0225 0.05" mass="0.2"
          friction="0.6 0.01 0.0001" class="object_collision"/>
    <geom name="object_body_visual" type="box" size="0.03 0.0225 0.05" class="visual"
          rgba="0.9 0.6 0.1 1"/>
  </body>
</mujoco>

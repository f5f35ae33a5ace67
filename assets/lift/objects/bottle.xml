<!-- Bottle: a cylinder r = 3 cm, 11 cm tall, with a shoulder (r = 2 cm, 1.5 cm) and a neck
   (r = 1.2 cm, 1.5 cm), 14 cm tall overall, standing upright. Body frame: origin at the centre
   of the bounding box, z along the axis (bottom face at z = -0.07). Default mass 0.25 kg (a
   part-filled plastic bottle, most of it low), friction 0.7. -->
<mujoco model="bottle">
  <body name="object" pos="0 0 0.47">
    <freejoint name="object_free"/>
    <geom name="object_body" type="cylinder" size="0.03 0.055" pos="0 0 -0.015" mass="0.225"
          friction="0.7 0.01 0.0001" class="object_collision"/>
    <geom name="object_shoulder" type="cylinder" size="0.02 0.0075" pos="0 0 0.0475"
          mass="0.015" friction="0.7 0.01 0.0001" class="object_collision"/>
    <geom name="object_neck" type="cylinder" size="0.012 0.0075" pos="0 0 0.0625" mass="0.01"
          friction="0.7 0.01 0.0001" class="object_collision"/>
    <geom name="object_body_visual" type="cylinder" size="0.03 0.055" pos="0 0 -0.015"
          class="visual" rgba="0.3 0.7 0.4 0.9"/>
    <geom name="object_shoulder_visual" type="cylinder" size="0.02 0.0075" pos="0 0 0.0475"
          class="visual" rgba="0.3 0.7 0.4 0.9"/>
    <geom name="object_neck_visual" type="cylinder" size="0.012 0.0075" pos="0 0 0.0625"
          class="visual" rgba="0.9 0.9 0.9 1"/>
  </body>
</mujoco>

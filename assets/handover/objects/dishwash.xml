<!-- dishwash: a 500 ml bottle of dishwashing liquid, 7.0 x 4.2 x 20.5 cm, 0.55 kg (full); flat
     body, rounded shoulder, narrow neck and cap.
     Body frame: origin at the centre of the bounding box, z up (the axis the person holds it
     by: the bottom face is at z = -0.1025). Units: m, kg. -->
<mujoco model="dishwash">
  <default>
    <default class="object">
      <geom contype="1" conaffinity="1" group="1" condim="4" friction="0.9 0.01 0.0001"/>
    </default>
  </default>
  <worldbody>
    <body name="object">
      <freejoint name="object_free"/>
      <geom name="body" class="object" type="box" size="0.035 0.021 0.08" pos="0 0 -0.0225" mass="0.49" rgba="0.55 0.8 0.2 1"/>
      <geom name="shoulder" class="object" type="capsule" size="0.021 0.014" pos="0 0 0.0575" quat="0.70710678 0 0.70710678 0" mass="0.03" rgba="0.55 0.8 0.2 1"/>
      <geom name="neck" class="object" type="cylinder" size="0.009 0.01" pos="0 0 0.0825" mass="0.01" rgba="0.9 0.9 0.9 1"/>
      <geom name="cap" class="object" type="cylinder" size="0.0125 0.0075" pos="0 0 0.095" mass="0.02" rgba="0.9 0.3 0.1 1"/>
    </body>
  </worldbody>
</mujoco>

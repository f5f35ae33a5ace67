<!-- lego_toy: two stacked toy bricks (9.6 x 4.8 x 3.8 cm below, 4.8 x 4.8 x 3.8 cm on its -x half)
     with 1.7 cm studs on every exposed top (a bumpy shape); 0.09 kg.
     Body frame: origin at the centre of the bounding box, z up (the axis the person holds it
     by: the bottom face is at z = -0.0465). Units: m, kg. -->
<mujoco model="lego_toy">
  <default>
    <default class="object">
      <geom contype="1" conaffinity="1" group="1" condim="4" friction="0.9 0.01 0.0001"/>
    </default>
  </default>
  <worldbody>
    <body name="object">
      <freejoint name="object_free"/>
      <geom name="lower" class="object" type="box" size="0.048 0.024 0.019" pos="0 0 -0.0275" mass="0.05" rgba="0.85 0.1 0.1 1"/>
      <geom name="upper" class="object" type="box" size="0.024 0.024 0.019" pos="-0.024 0 0.0105" mass="0.025" rgba="0.95 0.8 0.1 1"/>
      <geom class="object" type="cylinder" size="0.0093 0.0085" pos="0.012 -0.012 -0.0000" mass="0.002" rgba="0.85 0.1 0.1 1"/>
      <geom class="object" type="cylinder" size="0.0093 0.0085" pos="0.012 0.012 -0.0000" mass="0.002" rgba="0.85 0.1 0.1 1"/>
      <geom class="object" type="cylinder" size="0.0093 0.0085" pos="0.036 -0.012 -0.0000" mass="0.002" rgba="0.85 0.1 0.1 1"/>
      <geom class="object" type="cylinder" size="0.0093 0.0085" pos="0.036 0.012 -0.0000" mass="0.002" rgba="0.85 0.1 0.1 1"/>
      <geom class="object" type="cylinder" size="0.0093 0.0085" pos="-0.036 -0.012 0.038" mass="0.0015" rgba="0.95 0.8 0.1 1"/>
      <geom class="object" type="cylinder" size="0.0093 0.0085" pos="-0.036 0.012 0.038" mass="0.0015" rgba="0.95 0.8 0.1 1"/>
      <geom class="object" type="cylinder" size="0.0093 0.0085" pos="-0.012 -0.012 0.038" mass="0.0015" rgba="0.95 0.8 0.1 1"/>
      <geom class="object" type="cylinder" size="0.0093 0.0085" pos="-0.012 0.012 0.038" mass="0.0015" rgba="0.95 0.8 0.1 1"/>
    </body>
  </worldbody>
</mujoco>

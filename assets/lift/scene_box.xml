<!-- Lift scene with the box: table, three-finger hand and the object. -->
<mujoco model="lift_box">
  <include file="lift_common.xml"/>
  <worldbody>
    <include file="objects/box.xml"/>
  </worldbody>
</mujoco>

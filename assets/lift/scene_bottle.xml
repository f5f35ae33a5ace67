<!-- Lift scene with the bottle: table, three-finger hand and the object. -->
<mujoco model="lift_bottle">
  <include file="lift_common.xml"/>
  <worldbody>
    <include file="objects/bottle.xml"/>
  </worldbody>
</mujoco>

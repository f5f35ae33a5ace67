<!-- Lift scene with the stapler: table, three-finger hand and the object. -->
<mujoco model="lift_stapler">
  <include file="lift_common.xml"/>
  <worldbody>
    <include file="objects/stapler.xml"/>
  </worldbody>
</mujoco>

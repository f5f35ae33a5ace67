<!-- Push scene with the cylinder: table, finger and the object. -->
<mujoco model="push_cylinder">
  <include file="push_common.xml"/>
  <worldbody>
    <include file="objects/cylinder.xml"/>
  </worldbody>
</mujoco>

<!-- Push scene with the double_cylinder: table, finger and the object. -->
<mujoco model="push_double_cylinder">
  <include file="push_common.xml"/>
  <worldbody>
    <include file="objects/double_cylinder.xml"/>
  </worldbody>
</mujoco>

<!-- Push scene with the polyflap: table, finger and the object. -->
<mujoco model="push_polyflap">
  <include file="push_common.xml"/>
  <worldbody>
    <include file="objects/polyflap.xml"/>
  </worldbody>
</mujoco>

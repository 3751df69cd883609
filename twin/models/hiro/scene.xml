<mujoco model="hiro scene">
  <include file="robot.xml"/>

  <visual>
    <headlight diffuse="0.5 0.5 0.5" ambient="0.35 0.35 0.35" specular="0 0 0"/>
  </visual>

  <asset>
    <texture type="2d" name="floor" builtin="checker" mark="edge" rgb1="0.3 0.32 0.35" rgb2="0.25 0.27 0.3"
      markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="floor" texture="floor" texuniform="true" texrepeat="5 5" reflectance="0"/>
  </asset>

  <worldbody>
    <light name="ceiling" pos="0.4 0 2" dir="0 0 -1" directional="true" castshadow="false" diffuse="0.6 0.6 0.6"/>
    <!-- A finite plane with a coarse grid: an infinite one costs ~3 ms a frame on llvmpipe. -->
    <geom name="floor" type="plane" pos="0.3 0 -0.97" size="2 2 1" material="floor"/>
  </worldbody>
</mujoco>

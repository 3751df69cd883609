<mujoco model="hiro">
  <!--
    Kawada HIRO (HiroNX), written from the public kinematic facts collected in
    twin/models/hiro/README.md. Primitives only: Kawada's meshes may not be redistributed.
    Frames: WAIST is the world origin (x forward, y left, z up); the pedestal reaches the
    floor at z = -0.97.
  -->
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.002" integrator="implicitfast"/>

  <statistic center="0.3 0 0" extent="2"/>

  <visual>
    <global offwidth="640" offheight="480"/>
    <!-- No shadows or MSAA, coarse capsule caps: ~1.2 ms a 128x96 frame on llvmpipe. -->
    <quality shadowsize="0" offsamples="0" numstacks="4"/>
    <map znear="0.005" zfar="5"/>
  </visual>

  <default>
    <default class="hiro">
      <!-- URDF damping 0.2; armature stands in for the unpublished rotor inertia. -->
      <joint damping="0.2" armature="0.01"/>
      <position kp="300" kv="20"/>
      <site group="4" size="0.005" rgba="1 0.5 0 1"/>
      <default class="visual">
        <geom type="capsule" contype="0" conaffinity="0" group="2" density="0" material="shell"/>
      </default>
      <default class="collision">
        <geom type="capsule" group="3" density="0" rgba="0.9 0.3 0.3 0.3"/>
      </default>
      <default class="finger">
        <joint axis="0 0 1" range="-0.523599 0.523599"/>
        <position kp="10" kv="0.5"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="shell" rgba="0.85 0.85 0.88 1"/>
    <material name="dark" rgba="0.25 0.25 0.28 1"/>
    <material name="lens" rgba="0.05 0.05 0.05 1"/>
  </asset>

  <worldbody>
    <body name="WAIST" childclass="hiro">
      <!-- Pedestal (PCBOX) and pillar (BASE): bounding box and capsule derived from the VRML. -->
      <geom name="pedestal_visual" class="visual" type="box" pos="-0.183 0 -0.485" size="0.294 0.294 0.485" material="dark"/>
      <geom name="pedestal_collision" class="collision" type="box" pos="-0.183 0 -0.485" size="0.294 0.294 0.485"/>
      <geom name="pillar_visual" class="visual" fromto="0 0 0.012 0 0 0.218" size="0.064"/>
      <geom name="pillar_collision" class="collision" fromto="0 0 0.012 0 0 0.218" size="0.064"/>
      <body name="CHEST_JOINT0_Link">
        <!-- Kawada lists 0 kg for the chest; 3.0 kg is the NXO URDF's value. -->
        <inertial pos="-0.00493 -0.00098 0.34405" mass="3.0" diaginertia="0.06396 0.03108 0.05011"/>
        <joint name="CHEST_JOINT0" axis="0 0 1" range="-2.84489 2.84489"/>
        <geom name="chest_visual" class="visual" type="box" pos="-0.051 0.0005 0.392" size="0.136 0.2225 0.162"/>
        <geom name="chest_collision" class="collision" type="box" pos="-0.051 0.0005 0.392" size="0.136 0.2225 0.162"/>
        <body name="HEAD_JOINT0_Link" pos="0 0 0.5695">
          <inertial pos="-0.00002 0.00548 -0.00784" mass="0.317929" diaginertia="2.768e-4 1.301e-4 2.095e-4"/>
          <joint name="HEAD_JOINT0" axis="0 0 1" range="-1.22173 1.22173"/>
          <geom name="neck_visual" class="visual" fromto="-0.024 0.007 -0.002 -0.001 0.007 -0.002" size="0.044"/>
          <geom name="neck_collision" class="collision" fromto="-0.024 0.007 -0.002 -0.001 0.007 -0.002" size="0.044"/>
          <body name="HEAD_JOINT1_Link">
            <inertial pos="0.00001 -0.01668 0.01632" mass="0.0808593" diaginertia="8.07e-5 3.03e-5 6.64e-5"/>
            <joint name="HEAD_JOINT1" axis="0 1 0" range="-0.349066 1.22173"/>
            <geom name="head_visual" class="visual" fromto="-0.076 0 0.084 0.005 0 0.084" size="0.125"/>
            <geom name="head_collision" class="collision" fromto="-0.076 0 0.084 0.005 0 0.084" size="0.125"/>
          </body>
        </body>
        <!-- Right arm: the left arm with y negated and the shoulder roll flipped. -->
        <body name="RARM_JOINT0_Link" pos="0 -0.145 0.370296" euler="0.261799 0 0">
          <inertial pos="-0.00226 0.00521 0.01561" mass="1.32626" diaginertia="2.075e-3 2.403e-3 1.419e-3"/>
          <joint name="RARM_JOINT0" axis="0 0 1" range="-1.53589 1.53589"/>
          <geom name="rarm0_visual" class="visual" fromto="-0.001 -0.007 -0.032 -0.001 -0.007 0.066" size="0.064"/>
          <geom name="rarm0_collision" class="collision" fromto="-0.001 -0.007 -0.032 -0.001 -0.007 0.066" size="0.064"/>
          <body name="RARM_JOINT1_Link">
            <inertial pos="-0.00005 -0.05831 -0.10706" mass="1.14898" diaginertia="0.015417 0.014712 0.001266"/>
            <joint name="RARM_JOINT1" axis="0 1 0" range="-2.44346 1.0472"/>
            <geom name="rarm1_visual" class="visual" fromto="-0.022 -0.115 -0.241 -0.022 -0.115 -0.008" size="0.096"/>
            <geom name="rarm1_collision" class="collision" fromto="-0.022 -0.115 -0.241 -0.022 -0.115 -0.008" size="0.096"/>
            <body name="RARM_JOINT2_Link" pos="0 -0.095 -0.25">
              <inertial pos="-0.00002 -0.00167 -0.07151" mass="0.577518" diaginertia="1.440e-3 1.418e-3 1.97e-4"/>
              <joint name="RARM_JOINT2" axis="0 1 0" range="-2.75762 0"/>
              <geom name="rarm2_visual" class="visual" fromto="-0.017 -0.021 -0.108 -0.017 -0.021 -0.010" size="0.083"/>
              <geom name="rarm2_collision" class="collision" fromto="-0.017 -0.021 -0.108 -0.017 -0.021 -0.010" size="0.083"/>
              <body name="RARM_JOINT3_Link" pos="-0.03 0 0">
                <inertial pos="-0.00002 0.00396 -0.20273" mass="0.457418" diaginertia="6.92e-4 6.89e-4 1.35e-4"/>
                <joint name="RARM_JOINT3" axis="0 0 1" range="-2.87979 1.8326"/>
                <geom name="rarm3_visual" class="visual" fromto="0 -0.013 -0.235 0 -0.013 -0.163" size="0.055"/>
                <geom name="rarm3_collision" class="collision" fromto="0 -0.013 -0.235 0 -0.013 -0.163" size="0.055"/>
                <body name="RARM_JOINT4_Link" pos="0 0 -0.235">
                  <inertial pos="0.00243 -0.00380 -0.05770" mass="0.418434" diaginertia="5.20e-4 5.06e-4 1.40e-4"/>
                  <joint name="RARM_JOINT4" axis="0 1 0" range="-1.74533 1.74533"/>
                  <geom name="rarm4_visual" class="visual" fromto="-0.004 -0.022 -0.084 -0.004 -0.022 -0.008" size="0.059"/>
                  <geom name="rarm4_collision" class="collision" fromto="-0.004 -0.022 -0.084 -0.004 -0.022 -0.008" size="0.059"/>
                  <body name="RARM_JOINT5_Link" pos="-0.047 0 -0.09">
                    <inertial pos="-0.04848 0 -0.03890" mass="1.05156" diaginertia="1.941e-3 2.094e-3 3.58e-4"/>
                    <joint name="RARM_JOINT5" axis="1 0 0" range="-2.84489 2.84489"/>
                    <!-- HIRO wrist block (no hand modelled on the right arm). -->
                    <geom name="rarm5_visual" class="visual" type="box" pos="-0.005 0 -0.0155" size="0.034 0.043 0.0375"/>
                    <geom name="rarm5_collision" class="collision" type="box" pos="-0.005 0 -0.0155" size="0.034 0.043 0.0375"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
        <body name="LARM_JOINT0_Link" pos="0 0.145 0.370296" euler="-0.261799 0 0">
          <inertial pos="-0.00226 -0.00521 0.01561" mass="1.32626" diaginertia="2.075e-3 2.403e-3 1.419e-3"/>
          <joint name="LARM_JOINT0" axis="0 0 1" range="-1.53589 1.53589"/>
          <geom name="larm0_visual" class="visual" fromto="-0.001 0.007 -0.032 -0.001 0.007 0.066" size="0.064"/>
          <geom name="larm0_collision" class="collision" fromto="-0.001 0.007 -0.032 -0.001 0.007 0.066" size="0.064"/>
          <body name="LARM_JOINT1_Link">
            <inertial pos="-0.00005 0.05831 -0.10706" mass="1.14898" diaginertia="0.015417 0.014712 0.001266"/>
            <joint name="LARM_JOINT1" axis="0 1 0" range="-2.44346 1.0472"/>
            <geom name="larm1_visual" class="visual" fromto="-0.022 0.115 -0.241 -0.022 0.115 -0.008" size="0.096"/>
            <geom name="larm1_collision" class="collision" fromto="-0.022 0.115 -0.241 -0.022 0.115 -0.008" size="0.096"/>
            <body name="LARM_JOINT2_Link" pos="0 0.095 -0.25">
              <inertial pos="-0.00002 0.00167 -0.07151" mass="0.577518" diaginertia="1.440e-3 1.418e-3 1.97e-4"/>
              <joint name="LARM_JOINT2" axis="0 1 0" range="-2.75762 0"/>
              <geom name="larm2_visual" class="visual" fromto="-0.017 0.021 -0.108 -0.017 0.021 -0.010" size="0.083"/>
              <geom name="larm2_collision" class="collision" fromto="-0.017 0.021 -0.108 -0.017 0.021 -0.010" size="0.083"/>
              <body name="LARM_JOINT3_Link" pos="-0.03 0 0">
                <inertial pos="-0.00002 -0.00396 -0.20273" mass="0.457418" diaginertia="6.92e-4 6.89e-4 1.35e-4"/>
                <!-- HIRO range (DAE and URDF); the NEXTAGE OPEN mirrors it to -105..165 deg. -->
                <joint name="LARM_JOINT3" axis="0 0 1" range="-2.87979 1.8326"/>
                <geom name="larm3_visual" class="visual" fromto="0 0.013 -0.235 0 0.013 -0.163" size="0.055"/>
                <geom name="larm3_collision" class="collision" fromto="0 0.013 -0.235 0 0.013 -0.163" size="0.055"/>
                <body name="LARM_JOINT4_Link" pos="0 0 -0.235">
                  <inertial pos="0.00243 0.00380 -0.05770" mass="0.418434" diaginertia="5.20e-4 5.06e-4 1.40e-4"/>
                  <joint name="LARM_JOINT4" axis="0 1 0" range="-1.74533 1.74533"/>
                  <geom name="larm4_visual" class="visual" fromto="-0.004 0.022 -0.084 -0.004 0.022 -0.008" size="0.059"/>
                  <geom name="larm4_collision" class="collision" fromto="-0.004 0.022 -0.084 -0.004 0.022 -0.008" size="0.059"/>
                  <body name="LARM_JOINT5_Link" pos="-0.047 0 -0.09">
                    <!-- The hand extends along -x of this frame; fingers close along y. -->
                    <inertial pos="-0.04848 0 -0.03890" mass="1.05156" diaginertia="1.941e-3 2.094e-3 3.58e-4"/>
                    <joint name="LARM_JOINT5" axis="1 0 0" range="-2.84489 2.84489"/>
                    <geom name="larm5_visual" class="visual" type="box" pos="-0.005 0 -0.0155" size="0.034 0.043 0.0375"/>
                    <geom name="larm5_collision" class="collision" type="box" pos="-0.005 0 -0.0155" size="0.034 0.043 0.0375"/>
                    <geom name="wrist_cam_housing" class="visual" type="cylinder" pos="-0.038 0 0" quat="0.7071068 0 0.7071068 0" size="0.008 0.002" material="lens"/>
                    <!--
                      Virtual wrist camera at the palm centre, looking along the hand (-x) towards the
                      fingertips; image x = -y of this frame (the fingers' closing direction), image
                      up = -z. The site is the same frame, so Pinocchio (which has no cameras) sees it.
                      fovy 45 deg keeps the open fingertips (51 deg off axis) out of the picture.
                    -->
                    <camera name="wrist_cam" pos="-0.041 0 0" quat="0.5 -0.5 0.5 -0.5" fovy="45" resolution="640 480"/>
                    <site name="wrist_cam" pos="-0.041 0 0" quat="0.5 -0.5 0.5 -0.5"/>
                    <body name="LHAND_JOINT0_Link" pos="-0.0299 -0.033 0">
                      <inertial pos="-0.02 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
                      <joint name="LHAND_JOINT0" class="finger"/>
                      <geom name="lhand0_visual" class="visual" fromto="0 0 0 -0.0419 0 0" size="0.006"/>
                      <geom name="lhand0_collision" class="collision" fromto="0 0 0 -0.0419 0 0" size="0.006"/>
                      <body name="LHAND_JOINT1_Link" pos="-0.0419 0 0">
                        <inertial pos="-0.01 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
                        <joint name="LHAND_JOINT1" class="finger"/>
                        <geom name="lhand1_visual" class="visual" fromto="0 0 0 -0.019 0 0" size="0.007"/>
                        <geom name="lhand1_collision" class="collision" fromto="0 0 0 -0.019 0 0" size="0.007"/>
                      </body>
                    </body>
                    <body name="LHAND_JOINT2_Link" pos="-0.0299 0.033 0">
                      <inertial pos="-0.02 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
                      <joint name="LHAND_JOINT2" class="finger"/>
                      <geom name="lhand2_visual" class="visual" fromto="0 0 0 -0.0419 0 0" size="0.006"/>
                      <geom name="lhand2_collision" class="collision" fromto="0 0 0 -0.0419 0 0" size="0.006"/>
                      <body name="LHAND_JOINT3_Link" pos="-0.0419 0 0">
                        <inertial pos="-0.01 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
                        <joint name="LHAND_JOINT3" class="finger"/>
                        <geom name="lhand3_visual" class="visual" fromto="0 0 0 -0.019 0 0" size="0.007"/>
                        <geom name="lhand3_collision" class="collision" fromto="0 0 0 -0.019 0 0" size="0.007"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <!--
      Pairs the HIRO MoveIt SRDF disables, plus pairs that the conservative primitives make touch
      by construction: the pillar and chest (parent and child, but WAIST is welded to the world)
      and the shoulder and upper-arm capsules inside the chest box.
    -->
    <exclude body1="WAIST" body2="CHEST_JOINT0_Link"/>
    <exclude body1="CHEST_JOINT0_Link" body2="LARM_JOINT1_Link"/>
    <exclude body1="CHEST_JOINT0_Link" body2="RARM_JOINT1_Link"/>
    <exclude body1="CHEST_JOINT0_Link" body2="HEAD_JOINT1_Link"/>
    <exclude body1="HEAD_JOINT0_Link" body2="WAIST"/>
    <exclude body1="HEAD_JOINT1_Link" body2="WAIST"/>
    <exclude body1="HEAD_JOINT0_Link" body2="LARM_JOINT0_Link"/>
    <exclude body1="HEAD_JOINT0_Link" body2="LARM_JOINT1_Link"/>
    <exclude body1="HEAD_JOINT0_Link" body2="LARM_JOINT2_Link"/>
    <exclude body1="HEAD_JOINT0_Link" body2="LARM_JOINT3_Link"/>
    <exclude body1="HEAD_JOINT1_Link" body2="LARM_JOINT0_Link"/>
    <exclude body1="LARM_JOINT0_Link" body2="LARM_JOINT2_Link"/>
    <exclude body1="LARM_JOINT0_Link" body2="LARM_JOINT3_Link"/>
    <exclude body1="LARM_JOINT1_Link" body2="LARM_JOINT3_Link"/>
    <exclude body1="LARM_JOINT2_Link" body2="LARM_JOINT4_Link"/>
    <exclude body1="HEAD_JOINT0_Link" body2="RARM_JOINT0_Link"/>
    <exclude body1="HEAD_JOINT0_Link" body2="RARM_JOINT1_Link"/>
    <exclude body1="HEAD_JOINT0_Link" body2="RARM_JOINT2_Link"/>
    <exclude body1="HEAD_JOINT0_Link" body2="RARM_JOINT3_Link"/>
    <exclude body1="HEAD_JOINT1_Link" body2="RARM_JOINT0_Link"/>
    <exclude body1="RARM_JOINT0_Link" body2="RARM_JOINT2_Link"/>
    <exclude body1="RARM_JOINT0_Link" body2="RARM_JOINT3_Link"/>
    <exclude body1="RARM_JOINT1_Link" body2="RARM_JOINT3_Link"/>
    <exclude body1="RARM_JOINT2_Link" body2="RARM_JOINT4_Link"/>
    <exclude body1="LARM_JOINT0_Link" body2="RARM_JOINT0_Link"/>
    <exclude body1="LARM_JOINT0_Link" body2="RARM_JOINT1_Link"/>
    <exclude body1="LARM_JOINT0_Link" body2="RARM_JOINT2_Link"/>
    <exclude body1="LARM_JOINT0_Link" body2="RARM_JOINT3_Link"/>
    <exclude body1="RARM_JOINT0_Link" body2="LARM_JOINT1_Link"/>
    <exclude body1="RARM_JOINT0_Link" body2="LARM_JOINT2_Link"/>
    <exclude body1="RARM_JOINT0_Link" body2="LARM_JOINT3_Link"/>
    <exclude body1="CHEST_JOINT0_Link" body2="LARM_JOINT0_Link"/>
    <exclude body1="CHEST_JOINT0_Link" body2="RARM_JOINT0_Link"/>
  </contact>

  <actuator>
    <position class="hiro" name="CHEST_JOINT0" joint="CHEST_JOINT0" inheritrange="1"/>
    <position class="hiro" name="HEAD_JOINT0" joint="HEAD_JOINT0" inheritrange="1"/>
    <position class="hiro" name="HEAD_JOINT1" joint="HEAD_JOINT1" inheritrange="1"/>
    <position class="hiro" name="RARM_JOINT0" joint="RARM_JOINT0" inheritrange="1"/>
    <position class="hiro" name="RARM_JOINT1" joint="RARM_JOINT1" inheritrange="1"/>
    <position class="hiro" name="RARM_JOINT2" joint="RARM_JOINT2" inheritrange="1"/>
    <position class="hiro" name="RARM_JOINT3" joint="RARM_JOINT3" inheritrange="1"/>
    <position class="hiro" name="RARM_JOINT4" joint="RARM_JOINT4" inheritrange="1"/>
    <position class="hiro" name="RARM_JOINT5" joint="RARM_JOINT5" inheritrange="1"/>
    <position class="hiro" name="LARM_JOINT0" joint="LARM_JOINT0" inheritrange="1"/>
    <position class="hiro" name="LARM_JOINT1" joint="LARM_JOINT1" inheritrange="1"/>
    <position class="hiro" name="LARM_JOINT2" joint="LARM_JOINT2" inheritrange="1"/>
    <position class="hiro" name="LARM_JOINT3" joint="LARM_JOINT3" inheritrange="1"/>
    <position class="hiro" name="LARM_JOINT4" joint="LARM_JOINT4" inheritrange="1"/>
    <position class="hiro" name="LARM_JOINT5" joint="LARM_JOINT5" inheritrange="1"/>
    <position class="finger" name="LHAND_JOINT0" joint="LHAND_JOINT0" inheritrange="1"/>
    <position class="finger" name="LHAND_JOINT1" joint="LHAND_JOINT1" inheritrange="1"/>
    <position class="finger" name="LHAND_JOINT2" joint="LHAND_JOINT2" inheritrange="1"/>
    <position class="finger" name="LHAND_JOINT3" joint="LHAND_JOINT3" inheritrange="1"/>
  </actuator>

  <custom>
    <!-- Joint velocity limits [rad/s] in qpos order (HIRO COLLADA model; fingers: 2 rad/s, assumed). -->
    <numeric name="velocity_limit" data="2.268 2.618 4.363 3.002 2.321 3.997 2.618 4.363 5.236 3.002 2.321 3.997 2.618 4.363 5.236 2.0 2.0 2.0 2.0"/>
  </custom>

  <keyframe>
    <!-- goInitial (init_rtm) pose; the left hand open (HandOpen: the fingers at their +-30 deg stop, 93.9 mm). -->
    <key name="home"
      qpos="0 0 0 -0.010472 0 -1.745329 0.265290 0.164061 0.055851 0.010472 0 -1.745329 -0.265290 0.164061 -0.055851 0.523599 -0.523599 -0.523599 0.523599"
      ctrl="0 0 0 -0.010472 0 -1.745329 0.265290 0.164061 0.055851 0.010472 0 -1.745329 -0.265290 0.164061 -0.055851 0.523599 -0.523599 -0.523599 0.523599"/>
  </keyframe>
</mujoco>

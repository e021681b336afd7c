<!-- Drover spider: an 18-actuator hexapod (6 legs x hip yaw, hip pitch, knee). Authored for Drover. -->
<mujoco model="spider">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="0.005" integrator="implicitfast" iterations="20" ls_iterations="10"/>
  <visual><headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/></visual>
  <default>
    <joint limited="true" damping="0.5" armature="0.02"/>
    <geom density="400" condim="3" friction="1 0.5 0.5" rgba="0.55 0.35 0.2 1" contype="1" conaffinity="0"/>
    <position kp="60" kv="3" forcelimited="true" forcerange="-30 30" inheritrange="1"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.35 0.45 0.55" rgb2="0.2 0.28 0.36" width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="40 40" reflectance="0.1"/>
  </asset>
  <worldbody>
    <light directional="true" pos="0 0 5" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" type="plane" size="200 200 0.1" material="grid" contype="1" conaffinity="1" condim="3"/>
    <body name="torso" pos="0 0 0.38">
      <camera name="track" mode="trackcom" pos="0 -2.5 1.2" xyaxes="1 0 0 0 0.45 0.9"/>
      <freejoint name="root"/>
      <geom name="torso_geom" type="ellipsoid" size="0.25 0.25 0.08" rgba="0.3 0.25 0.2 1"/>
    <body name="leg0_coxa" pos="0.1905 0.1100 0" euler="0 0 30">
      <joint name="leg0_hip_yaw" type="hinge" axis="0 0 1" range="-30 30"/>
      <geom name="leg0_coxa_geom" type="capsule" fromto="0 0 0 0.08 0 0" size="0.04"/>
      <body name="leg0_femur" pos="0.08 0 0">
        <joint name="leg0_hip_pitch" type="hinge" axis="0 -1 0" range="-40 40"/>
        <geom name="leg0_femur_geom" type="capsule" fromto="0 0 0 0.22 0 0" size="0.035"/>
        <body name="leg0_tibia" pos="0.22 0 0">
          <joint name="leg0_knee" type="hinge" axis="0 -1 0" range="-50 50"/>
          <geom name="leg0_tibia_geom" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03"/>
          <geom name="leg0_foot" type="sphere" pos="0 0 -0.3" size="0.04" friction="1.5 0.05 0.01" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
    </body>
    <body name="leg1_coxa" pos="0.0000 0.2200 0" euler="0 0 90">
      <joint name="leg1_hip_yaw" type="hinge" axis="0 0 1" range="-30 30"/>
      <geom name="leg1_coxa_geom" type="capsule" fromto="0 0 0 0.08 0 0" size="0.04"/>
      <body name="leg1_femur" pos="0.08 0 0">
        <joint name="leg1_hip_pitch" type="hinge" axis="0 -1 0" range="-40 40"/>
        <geom name="leg1_femur_geom" type="capsule" fromto="0 0 0 0.22 0 0" size="0.035"/>
        <body name="leg1_tibia" pos="0.22 0 0">
          <joint name="leg1_knee" type="hinge" axis="0 -1 0" range="-50 50"/>
          <geom name="leg1_tibia_geom" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03"/>
          <geom name="leg1_foot" type="sphere" pos="0 0 -0.3" size="0.04" friction="1.5 0.05 0.01" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
    </body>
    <body name="leg2_coxa" pos="-0.1905 0.1100 0" euler="0 0 150">
      <joint name="leg2_hip_yaw" type="hinge" axis="0 0 1" range="-30 30"/>
      <geom name="leg2_coxa_geom" type="capsule" fromto="0 0 0 0.08 0 0" size="0.04"/>
      <body name="leg2_femur" pos="0.08 0 0">
        <joint name="leg2_hip_pitch" type="hinge" axis="0 -1 0" range="-40 40"/>
        <geom name="leg2_femur_geom" type="capsule" fromto="0 0 0 0.22 0 0" size="0.035"/>
        <body name="leg2_tibia" pos="0.22 0 0">
          <joint name="leg2_knee" type="hinge" axis="0 -1 0" range="-50 50"/>
          <geom name="leg2_tibia_geom" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03"/>
          <geom name="leg2_foot" type="sphere" pos="0 0 -0.3" size="0.04" friction="1.5 0.05 0.01" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
    </body>
    <body name="leg3_coxa" pos="-0.1905 -0.1100 0" euler="0 0 210">
      <joint name="leg3_hip_yaw" type="hinge" axis="0 0 1" range="-30 30"/>
      <geom name="leg3_coxa_geom" type="capsule" fromto="0 0 0 0.08 0 0" size="0.04"/>
      <body name="leg3_femur" pos="0.08 0 0">
        <joint name="leg3_hip_pitch" type="hinge" axis="0 -1 0" range="-40 40"/>
        <geom name="leg3_femur_geom" type="capsule" fromto="0 0 0 0.22 0 0" size="0.035"/>
        <body name="leg3_tibia" pos="0.22 0 0">
          <joint name="leg3_knee" type="hinge" axis="0 -1 0" range="-50 50"/>
          <geom name="leg3_tibia_geom" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03"/>
          <geom name="leg3_foot" type="sphere" pos="0 0 -0.3" size="0.04" friction="1.5 0.05 0.01" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
    </body>
    <body name="leg4_coxa" pos="-0.0000 -0.2200 0" euler="0 0 270">
      <joint name="leg4_hip_yaw" type="hinge" axis="0 0 1" range="-30 30"/>
      <geom name="leg4_coxa_geom" type="capsule" fromto="0 0 0 0.08 0 0" size="0.04"/>
      <body name="leg4_femur" pos="0.08 0 0">
        <joint name="leg4_hip_pitch" type="hinge" axis="0 -1 0" range="-40 40"/>
        <geom name="leg4_femur_geom" type="capsule" fromto="0 0 0 0.22 0 0" size="0.035"/>
        <body name="leg4_tibia" pos="0.22 0 0">
          <joint name="leg4_knee" type="hinge" axis="0 -1 0" range="-50 50"/>
          <geom name="leg4_tibia_geom" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03"/>
          <geom name="leg4_foot" type="sphere" pos="0 0 -0.3" size="0.04" friction="1.5 0.05 0.01" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
    </body>
    <body name="leg5_coxa" pos="0.1905 -0.1100 0" euler="0 0 330">
      <joint name="leg5_hip_yaw" type="hinge" axis="0 0 1" range="-30 30"/>
      <geom name="leg5_coxa_geom" type="capsule" fromto="0 0 0 0.08 0 0" size="0.04"/>
      <body name="leg5_femur" pos="0.08 0 0">
        <joint name="leg5_hip_pitch" type="hinge" axis="0 -1 0" range="-40 40"/>
        <geom name="leg5_femur_geom" type="capsule" fromto="0 0 0 0.22 0 0" size="0.035"/>
        <body name="leg5_tibia" pos="0.22 0 0">
          <joint name="leg5_knee" type="hinge" axis="0 -1 0" range="-50 50"/>
          <geom name="leg5_tibia_geom" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03"/>
          <geom name="leg5_foot" type="sphere" pos="0 0 -0.3" size="0.04" friction="1.5 0.05 0.01" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
    </body>
    </body>
  </worldbody>
  <actuator>
    <position name="leg0_hip_yaw_servo" joint="leg0_hip_yaw"/>
    <position name="leg0_hip_pitch_servo" joint="leg0_hip_pitch"/>
    <position name="leg0_knee_servo" joint="leg0_knee"/>
    <position name="leg1_hip_yaw_servo" joint="leg1_hip_yaw"/>
    <position name="leg1_hip_pitch_servo" joint="leg1_hip_pitch"/>
    <position name="leg1_knee_servo" joint="leg1_knee"/>
    <position name="leg2_hip_yaw_servo" joint="leg2_hip_yaw"/>
    <position name="leg2_hip_pitch_servo" joint="leg2_hip_pitch"/>
    <position name="leg2_knee_servo" joint="leg2_knee"/>
    <position name="leg3_hip_yaw_servo" joint="leg3_hip_yaw"/>
    <position name="leg3_hip_pitch_servo" joint="leg3_hip_pitch"/>
    <position name="leg3_knee_servo" joint="leg3_knee"/>
    <position name="leg4_hip_yaw_servo" joint="leg4_hip_yaw"/>
    <position name="leg4_hip_pitch_servo" joint="leg4_hip_pitch"/>
    <position name="leg4_knee_servo" joint="leg4_knee"/>
    <position name="leg5_hip_yaw_servo" joint="leg5_hip_yaw"/>
    <position name="leg5_hip_pitch_servo" joint="leg5_hip_pitch"/>
    <position name="leg5_knee_servo" joint="leg5_knee"/>
  </actuator>
</mujoco>

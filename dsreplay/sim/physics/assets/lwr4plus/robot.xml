<!--
  KUKA LWR 4+ (7-DOF lightweight robot) for dsreplay's physics simulator.

  Kinematics from the published data sheet / DH parameters of the LWR 4+ (all link offsets a_i = 0,
  alternating z / y joint axes, axis signs as in the KUKA convention):
    base to shoulder (joint 2 axis) 0.3105 m (0.11 m base + 0.2005 m), shoulder to elbow (joint 4)
    0.40 m, elbow to wrist (joint 6) 0.39 m, wrist to flange 0.078 m.
  Joint limits +-170, +-120, +-170, +-120, +-170, +-120, +-170 deg; torque limits 176, 176, 100, 100,
  100, 30, 30 N m.
  Dynamics: nominal link masses of the published identifications (2.7, 2.7, 2.6, 2.6, 1.7, 1.6,
  0.3 kg), inertias computed by MuJoCo from the capsule geoms (group 0, as robosuite's
  inertiagrouprange="0 0" expects), small viscous/Coulomb joint friction and an armature standing
  for the motor inertia left after the LWR's joint-torque feedback.
  Geometry: simple capsules; robot geoms never collide (contype/conaffinity 0): only the tool does.
-->
<mujoco model="lwr4plus">
    <compiler angle="radian"/>
    <actuator>
        <motor ctrllimited="true" ctrlrange="-176.0 176.0" joint="joint_1" name="torq_j1"/>
        <motor ctrllimited="true" ctrlrange="-176.0 176.0" joint="joint_2" name="torq_j2"/>
        <motor ctrllimited="true" ctrlrange="-100.0 100.0" joint="joint_3" name="torq_j3"/>
        <motor ctrllimited="true" ctrlrange="-100.0 100.0" joint="joint_4" name="torq_j4"/>
        <motor ctrllimited="true" ctrlrange="-100.0 100.0" joint="joint_5" name="torq_j5"/>
        <motor ctrllimited="true" ctrlrange="-30.0 30.0" joint="joint_6" name="torq_j6"/>
        <motor ctrllimited="true" ctrlrange="-30.0 30.0" joint="joint_7" name="torq_j7"/>
    </actuator>
    <worldbody>
        <body name="base" pos="0 0 0">
            <camera mode="fixed" name="robotview" pos="-1.2 0 0.7" quat="0.653 0.271 -0.271 -0.653"/>
            <inertial diaginertia="0 0 0" mass="0" pos="0 0 0"/>
            <body name="link_0" pos="0 0 0">
                <geom name="link_0_visual" type="cylinder" size="0.075 0.055" pos="0 0 0.055"
                      contype="0" conaffinity="0" group="1" rgba="0.35 0.35 0.38 1"/>
                <body name="link_1" pos="0 0 0.11">
                    <site name="right_center" pos="0 0 0" size="0.01" rgba="1 0.3 0.3 1" group="2"/>
                    <joint name="joint_1" pos="0 0 0" axis="0 0 1" limited="true"
                           range="-2.96706 2.96706" damping="0.3" frictionloss="0.1" armature="0.2"/>
                    <geom name="link_1_collision" type="capsule" fromto="0 0 0.02 0 0 0.18" size="0.065"
                          mass="2.7" contype="0" conaffinity="0" group="0" rgba="1 0.45 0.05 1"/>
                    <geom name="link_1_visual" type="capsule" fromto="0 0 0.02 0 0 0.18" size="0.065"
                          contype="0" conaffinity="0" group="1" rgba="1 0.45 0.05 1"/>
                    <body name="link_2" pos="0 0 0.2005">
                        <joint name="joint_2" pos="0 0 0" axis="0 -1 0" limited="true"
                               range="-2.0944 2.0944" damping="0.3" frictionloss="0.1" armature="0.2"/>
                        <geom name="link_2_collision" type="capsule" fromto="0 0 0 0 0 0.19"
                              size="0.065" mass="2.7" contype="0" conaffinity="0" group="0"
                              rgba="1 0.45 0.05 1"/>
                        <geom name="link_2_visual" type="capsule" fromto="0 0 0 0 0 0.19" size="0.065"
                              contype="0" conaffinity="0" group="1" rgba="1 0.45 0.05 1"/>
                        <body name="link_3" pos="0 0 0.2">
                            <joint name="joint_3" pos="0 0 0" axis="0 0 1" limited="true"
                                   range="-2.96706 2.96706" damping="0.3" frictionloss="0.1"
                                   armature="0.12"/>
                            <geom name="link_3_collision" type="capsule" fromto="0 0 0.01 0 0 0.19"
                                  size="0.06" mass="2.6" contype="0" conaffinity="0" group="0"
                                  rgba="1 0.45 0.05 1"/>
                            <geom name="link_3_visual" type="capsule" fromto="0 0 0.01 0 0 0.19"
                                  size="0.06" contype="0" conaffinity="0" group="1"
                                  rgba="1 0.45 0.05 1"/>
                            <body name="link_4" pos="0 0 0.2">
                                <joint name="joint_4" pos="0 0 0" axis="0 1 0" limited="true"
                                       range="-2.0944 2.0944" damping="0.3" frictionloss="0.1"
                                       armature="0.12"/>
                                <geom name="link_4_collision" type="capsule"
                                      fromto="0 0 0 0 0 0.185" size="0.06" mass="2.6" contype="0"
                                      conaffinity="0" group="0" rgba="1 0.45 0.05 1"/>
                                <geom name="link_4_visual" type="capsule" fromto="0 0 0 0 0 0.185"
                                      size="0.06" contype="0" conaffinity="0" group="1"
                                      rgba="1 0.45 0.05 1"/>
                                <body name="link_5" pos="0 0 0.195">
                                    <joint name="joint_5" pos="0 0 0" axis="0 0 1" limited="true"
                                           range="-2.96706 2.96706" damping="0.2" frictionloss="0.05"
                                           armature="0.05"/>
                                    <geom name="link_5_collision" type="capsule"
                                          fromto="0 0 0.01 0 0 0.18" size="0.055" mass="1.7"
                                          contype="0" conaffinity="0" group="0"
                                          rgba="1 0.45 0.05 1"/>
                                    <geom name="link_5_visual" type="capsule"
                                          fromto="0 0 0.01 0 0 0.18" size="0.055" contype="0"
                                          conaffinity="0" group="1" rgba="1 0.45 0.05 1"/>
                                    <body name="link_6" pos="0 0 0.195">
                                        <joint name="joint_6" pos="0 0 0" axis="0 -1 0"
                                               limited="true" range="-2.0944 2.0944" damping="0.2"
                                               frictionloss="0.05" armature="0.05"/>
                                        <geom name="link_6_collision" type="capsule"
                                              fromto="0 -0.04 0 0 0.04 0" size="0.055" mass="1.6"
                                              contype="0" conaffinity="0" group="0"
                                              rgba="0.35 0.35 0.38 1"/>
                                        <geom name="link_6_visual" type="capsule"
                                              fromto="0 -0.04 0 0 0.04 0" size="0.055" contype="0"
                                              conaffinity="0" group="1" rgba="0.35 0.35 0.38 1"/>
                                        <body name="link_7" pos="0 0 0.05">
                                            <joint name="joint_7" pos="0 0 0" axis="0 0 1"
                                                   limited="true" range="-2.96706 2.96706"
                                                   damping="0.1" frictionloss="0.02"
                                                   armature="0.03"/>
                                            <geom name="link_7_collision" type="cylinder"
                                                  size="0.04 0.014" pos="0 0 0.014" mass="0.3"
                                                  contype="0" conaffinity="0" group="0"
                                                  rgba="0.35 0.35 0.38 1"/>
                                            <geom name="link_7_visual" type="cylinder"
                                                  size="0.04 0.014" pos="0 0 0.014" contype="0"
                                                  conaffinity="0" group="1"
                                                  rgba="0.35 0.35 0.38 1"/>
                                            <!-- flange: 0.078 m from the wrist centre -->
                                            <body name="right_hand" pos="0 0 0.028">
                                                <camera mode="fixed" name="eye_in_hand"
                                                        pos="0.05 0 0" quat="0 0.707108 0.707108 0"
                                                        fovy="75"/>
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
</mujoco>

<!--
  Polishing tool with a 6-axis force/torque sensor, mounted on the robot flange (a robosuite
  "gripper" without actuators).

  tool / ft_frame: the sensor's measuring frame at the flange (z out of the flange). The MuJoCo
  force and torque sensors on it measure the wrench the tool (everything below the sensor)
  exchanges with the robot: tool weight and inertia plus whatever acts on the tool (the human's
  hand on the tool body, the table on the pad).
  pad: a compliant polishing pad (sponge) on a passive slide joint along the tool axis, spring
  ~800 N/m, 20 mm travel; the pad/table contact itself is stiff (solref 0.04 s, a
  softer contact makes the small pad mass hop under friction), friction low (wet polishing).
  eef / grip_site: the tool centre point (TCP), at the bottom of the uncompressed pad, on the
  rigid tool (what the robot's forward kinematics reports).
-->
<mujoco model="dsreplay_polishing_tool">
    <worldbody>
        <body name="tool" pos="0 0 0">
            <site name="ft_frame" pos="0 0 0" size="0.006" rgba="1 0 0 1" type="sphere" group="1"/>
            <inertial pos="0 0 0.045" mass="0.35" diaginertia="3e-4 3e-4 1.5e-4"/>
            <geom name="ft_sensor_visual" type="cylinder" size="0.0375 0.0165" pos="0 0 0.0165"
                  contype="0" conaffinity="0" group="1" rgba="0.7 0.7 0.72 1"/>
            <geom name="rod_visual" type="cylinder" size="0.015 0.03" pos="0 0 0.063"
                  contype="0" conaffinity="0" group="1" rgba="0.2 0.2 0.2 1"/>
            <geom name="holder_visual" type="cylinder" size="0.03 0.004" pos="0 0 0.096"
                  contype="0" conaffinity="0" group="1" rgba="0.2 0.2 0.2 1"/>
            <body name="pad_body" pos="0 0 0.11">
                <joint name="pad_joint" type="slide" axis="0 0 -1" limited="true"
                       range="0 0.02" stiffness="800" damping="8" armature="0.01"/>
                <inertial pos="0 0 0" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
                <geom name="pad" type="sphere" size="0.02" pos="0 0 0" group="0" condim="3"
                      friction="0.05 0.005 0.0001" solref="0.04 1" solimp="0.95 0.99 0.001"
                      rgba="0.95 0.85 0.3 1"/>
            </body>
            <body name="eef" pos="0 0 0.13" quat="1 0 0 0">
                <site name="grip_site" pos="0 0 0" size="0.005" rgba="1 0 0 0.5" type="sphere"
                      group="1"/>
                <site name="ee_x" pos="0.05 0 0" size="0.003 0.05" quat="0.707105 0 0.707108 0"
                      rgba="1 0 0 0" type="cylinder" group="1"/>
                <site name="ee_y" pos="0 0.05 0" size="0.003 0.05" quat="0.707105 0.707108 0 0"
                      rgba="0 1 0 0" type="cylinder" group="1"/>
                <site name="ee_z" pos="0 0 0.05" size="0.003 0.05" quat="1 0 0 0" rgba="0 0 1 0"
                      type="cylinder" group="1"/>
                <site name="grip_site_cylinder" pos="0 0 0" size="0.002 2" rgba="0 1 0 0.3"
                      type="cylinder" group="1"/>
            </body>
        </body>
    </worldbody>
    <sensor>
        <force name="force_ee" site="ft_frame"/>
        <torque name="torque_ee" site="ft_frame"/>
    </sensor>
</mujoco>

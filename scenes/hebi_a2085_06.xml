<!--
HEBI Robotics A-2085-06: a 6-DoF arm of X-series actuators.

Kinematic chain (every joint turns about the output axis of its actuator):
  J1 X8-9  (base, vertical axis)  -> heavy bracket
  J2 X8-16 (shoulder)             -> tube link, 0.325 m
  J3 X8-9  (elbow)                -> tube link, 0.325 m
  J4 X5-1  (wrist 1)              -> light bracket
  J5 X5-1  (wrist 2)              -> light bracket
  J6 X5-1  (wrist 3, tool flange)

Masses (kg) from HEBI's published part data: X8-9 0.480, X8-16 0.500, X5-1 0.315,
0.325 m tube link 0.402, heavy bracket 0.215, light bracket 0.100.  Each part is a geom
carrying its own mass; MuJoCo builds the body inertias from them.  An actuator housing is
a 0.110 x 0.074 x 0.045 m box whose output face lies 0.045 m along its axis.

Zero configuration: the arm stretched horizontally along +x of its base frame, with J2,
J3 and J4 about +y, J5 about +z and J6 about +x.  The X-series actuators are
series-elastic; they are modelled as rigid joints with viscous damping (0.5 N m s/rad for
X8, 0.1 for X5) and the reflected rotor inertia as armature.  Effort limits are the
actuators' peak torques (20 / 38 / 2.5 N m), applied as actuator force ranges; the speed
limits (3.14 / 1.57 / 9.4 rad/s) are stored as the custom numeric `velocity_limit` for the
plant to report.  No geom collides: the cooperative plant is contact-free.
-->
<mujoco model="hebi_a2085_06">
  <compiler angle="radian" autolimits="true"/>
  <custom>
    <numeric name="velocity_limit" data="3.14 1.57 3.14 9.4 9.4 9.4"/>
  </custom>
  <default>
    <geom contype="0" conaffinity="0" density="0" rgba="0.8 0.15 0.15 1"/>
    <default class="x8">
      <joint damping="0.5" armature="0.03"/>
    </default>
    <default class="x8_16">
      <joint damping="0.5" armature="0.06"/>
    </default>
    <default class="x5">
      <joint damping="0.1" armature="0.005"/>
    </default>
    <default class="housing">
      <geom type="box" rgba="0.15 0.15 0.15 1"/>
    </default>
    <default class="tube">
      <geom type="cylinder" size="0.02" rgba="0.6 0.6 0.65 1"/>
    </default>
  </default>
  <worldbody>
    <body name="base">
      <!-- J1 housing: X8-9, axis +z, output face at z = 0.045 (fixed to the base). -->
      <geom name="j1_housing" class="housing" size="0.037 0.055 0.0225" pos="0 0 0.0225" mass="0.480"/>
      <body name="shoulder_bracket" pos="0 0 0.045">
        <joint name="j1" class="x8" axis="0 0 1"/>
        <geom name="heavy_bracket" type="box" size="0.04 0.04 0.03" pos="0 0 0.03" mass="0.215" rgba="0.3 0.3 0.3 1"/>
        <!-- J2 housing: X8-16 with its axis along +y, output face at y = 0. -->
        <geom name="j2_housing" class="housing" size="0.037 0.0225 0.055" pos="0 -0.0225 0.06" mass="0.500"/>
        <body name="upper_link" pos="0 0 0.06">
          <joint name="j2" class="x8_16" axis="0 1 0"/>
          <geom name="upper_tube" class="tube" fromto="0 0.02 0 0.325 0.02 0" mass="0.402"/>
          <!-- J3 housing: X8-9 on the tube end, axis +y. -->
          <geom name="j3_housing" class="housing" size="0.055 0.0225 0.037" pos="0.325 0.0425 0" mass="0.480"/>
          <body name="fore_link" pos="0.325 0.065 0">
            <joint name="j3" class="x8" axis="0 1 0"/>
            <geom name="fore_tube" class="tube" fromto="0 0.02 0 0.325 0.02 0" mass="0.402"/>
            <!-- J4 housing: X5-1 on the tube end, axis +y. -->
            <geom name="j4_housing" class="housing" size="0.055 0.0225 0.037" pos="0.325 0.0425 0" mass="0.315"/>
            <body name="wrist1" pos="0.325 0.065 0">
              <joint name="j4" class="x5" axis="0 1 0"/>
              <geom name="light_bracket1" type="box" size="0.03 0.02 0.03" pos="0.03 0.02 0" mass="0.100" rgba="0.3 0.3 0.3 1"/>
              <!-- J5 housing: X5-1 with its axis along +z. -->
              <geom name="j5_housing" class="housing" size="0.055 0.037 0.0225" pos="0.06 0.02 0" mass="0.315"/>
              <body name="wrist2" pos="0.06 0.02 0.0225">
                <joint name="j5" class="x5" axis="0 0 1"/>
                <geom name="light_bracket2" type="box" size="0.03 0.03 0.02" pos="0 0 0.03" mass="0.100" rgba="0.3 0.3 0.3 1"/>
                <!-- J6 housing: X5-1 with its axis along +x. -->
                <geom name="j6_housing" class="housing" size="0.0225 0.037 0.055" pos="0.03 0 0.05" mass="0.315"/>
                <body name="flange" pos="0.0525 0 0.05">
                  <joint name="j6" class="x5" axis="1 0 0"/>
                  <geom name="tool" type="cylinder" fromto="0 0 0 0.02 0 0" size="0.03" mass="0.05" rgba="0.9 0.9 0.9 1"/>
                  <!-- Grasp point p_i: the centre of the tool plate. -->
                  <site name="ee" pos="0.02 0 0" size="0.01"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="j1" joint="j1" forcerange="-20 20" ctrlrange="-20 20"/>
    <motor name="j2" joint="j2" forcerange="-38 38" ctrlrange="-38 38"/>
    <motor name="j3" joint="j3" forcerange="-20 20" ctrlrange="-20 20"/>
    <motor name="j4" joint="j4" forcerange="-2.5 2.5" ctrlrange="-2.5 2.5"/>
    <motor name="j5" joint="j5" forcerange="-2.5 2.5" ctrlrange="-2.5 2.5"/>
    <motor name="j6" joint="j6" forcerange="-2.5 2.5" ctrlrange="-2.5 2.5"/>
  </actuator>
</mujoco>

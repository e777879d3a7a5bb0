<!--
HEBI Robotics A-2085-06: a 6-DoF arm of X-series actuators, as HEBI describes it.

Source of every kinematic and inertial number: HEBI's public robot description
(HebiRobotics/hebi_description: hrdf/A-2085-06.hrdf, urdf/kits/A-2085-06.urdf.xacro and the
component macros actuator, bracket, output and link.xacro).  The kit, proximal to distal:

  J1 X8-9   base, axis vertical     -> bracket X5HeavyRightOutside
  J2 X8-16  shoulder                -> link X5, extension 0.325 m, twist pi
  J3 X8-9   elbow                   -> link X5, extension 0.325 m, twist pi
  J4 X5-1   wrist 1                 -> bracket X5LightRight
  J5 X5-1   wrist 2                 -> bracket X5LightRight
  J6 X5-1   wrist 3                 -> end effector (HEBI's default: 1 g at the J6 output frame)

Frames follow HEBI's: every moving body below is the output frame of its actuator (z along
the joint axis, the joint at the body origin), so joint angles and zero pose are HEBI's.  An
X8 output face lies 0.045 m along its actuator's z, an X5's 0.031 m.  At q = 0 the arm is
stretched along +x of the base at the J2 height (0.100 m); the joint axes at q = 0 are, in
the base frame, J1 +z, J2 -y, J3 +y, J4 -y, J5 -z, J6 +y.  J4 and J5 axes intersect, and so
do J5 and J6, 0.114 m lower; the wrist sits 0.1085 m to the side (-y) of the J1 axis.

Parts are jointless bodies carrying HEBI's inertial values (mass, centre of mass, inertia
tensor in the part's own frame); the compiler fuses them into the moving body they are
fixed to (compiler fusestatic), so each arm has seven bodies.  Masses (kg): X8-9 0.480,
X8-16 0.500, X5-1 0.315, heavy bracket 0.215, light bracket 0.100, 0.325 m link 0.402
(HEBI's formula 0.4 (extension + 0.03) + 0.26).  Bracket inertias are HEBI's own
approximation (a sphere of radius 0.06 m), the links' a thin rod.  The J1 housing is fixed
to the world.  Geoms are visual only: massless, and no geom collides (the plant is
contact-free).

The actuator model is ours, not HEBI's description (where HEBI gives a number, it is used):
  * damping 0.5 N m s/rad (X8) and 0.1 (X5): HEBI's URDF values.  HEBI also lists Coulomb
    friction of the same size; it is left out (it would make the dynamics non-smooth).
  * effort limits 20 / 38 / 2.5 N m (X8-9 / X8-16 / X5-1) and speed limits 3.142 / 1.571 /
    9.425 rad/s: HEBI's URDF limits.  The speed limits are the custom numeric
    velocity_limit that the plant reports; MuJoCo does not enforce them.
  * rotor armature 0.03 / 0.06 / 0.005 kg m^2 (X8-9 / X8-16 / X5-1): an ESTIMATE, kept from
    the previous arm model.  HEBI publishes no rotor inertia for the X-series; these are
    of the order of a small brushless rotor reflected through a reduction of several hundred
    to one, to be replaced by values measured on a real arm.
  * the series-elastic spring of the X-series is modelled as rigid.
-->
<mujoco model="hebi_a2085_06">
  <compiler angle="radian" autolimits="true" fusestatic="true"/>
  <custom>
    <numeric name="velocity_limit" data="3.142 1.571 3.142 9.425 9.425 9.425"/>
  </custom>
  <default>
    <geom contype="0" conaffinity="0" density="0" rgba="0.82 0.06 0.06 1"/>
    <default class="x8_9">
      <joint damping="0.5" armature="0.03"/>
    </default>
    <default class="x8_16">
      <joint damping="0.5" armature="0.06"/>
    </default>
    <default class="x5_1">
      <joint damping="0.1" armature="0.005"/>
    </default>
    <!-- Housings drawn in the actuator's input frame: output axis along z at x = y = 0. -->
    <default class="x8_housing">
      <geom type="box" size="0.055 0.037 0.0225" pos="-0.02 0 0.0225"/>
    </default>
    <default class="x5_housing">
      <geom type="box" size="0.055 0.037 0.0155" pos="-0.02 0 0.0155"/>
    </default>
    <default class="bracket">
      <geom type="box" rgba="0.96 0.945 0.871 1"/>
    </default>
    <default class="tube">
      <geom type="cylinder" size="0.016" rgba="0.1 0.1 0.1 1"/>
    </default>
  </default>
  <worldbody>
    <!-- HEBI base_link = the J1 actuator's input frame. -->
    <body name="base">
      <inertial pos="-0.0145 -0.0031 0.0242" mass="0.480"
                fullinertia="0.000246 0.000380 0.000463 0.0000444 0.0000266 0.00000422"/>
      <geom name="j1_housing" class="x8_housing"/>
      <!-- J1 output: bracket X5HeavyRightOutside. -->
      <body name="bracket_1" pos="0 0 0.045">
        <joint name="j1" class="x8_9" axis="0 0 1"/>
        <inertial pos="0 -0.01875 0.0275" mass="0.215" diaginertia="0.0003096 0.0003096 0.0003096"/>
        <geom name="heavy_bracket" class="bracket" size="0.03 0.0375 0.005" pos="0 -0.0075 0.005"/>
        <geom name="heavy_bracket_side" class="bracket" size="0.03 0.004 0.03" pos="0 -0.0415 0.03"/>
        <!-- J2 X8-16 housing, its input face on the bracket's output (HEBI output.xacro). -->
        <body name="j2_housing" pos="0 -0.0375 0.055" quat="0.7071067811865476 0.7071067811865476 0 0">
          <inertial pos="-0.0145 -0.0031 0.0242" mass="0.500"
                    fullinertia="0.000246 0.000380 0.000463 0.0000444 0.0000266 0.00000422"/>
          <geom name="j2_housing" class="x8_housing"/>
        </body>
        <!-- J2 output: link 1 (0.325 m, twist pi). -->
        <body name="link_1" pos="0 -0.0825 0.055" quat="0.7071067811865476 0.7071067811865476 0 0">
          <joint name="j2" class="x8_16" axis="0 0 1"/>
          <inertial pos="0.1625 0 0.02" mass="0.402" diaginertia="0.0000804 0.0036188 0.0036188"/>
          <geom name="link_1_tube" class="tube" fromto="0.0127 0 0.02 0.3123 0 0.02"/>
          <!-- J3 X8-9 housing at the link's output: 0.325 m along x, turned pi about x. -->
          <body name="j3_housing" pos="0.325 0 0" quat="0 1 0 0">
            <inertial pos="-0.0145 -0.0031 0.0242" mass="0.480"
                      fullinertia="0.000246 0.000380 0.000463 0.0000444 0.0000266 0.00000422"/>
            <geom name="j3_housing" class="x8_housing"/>
          </body>
          <!-- J3 output: link 2 (0.325 m, twist pi). -->
          <body name="link_2" pos="0.325 0 -0.045" quat="0 1 0 0">
            <joint name="j3" class="x8_9" axis="0 0 1"/>
            <inertial pos="0.1625 0 0.02" mass="0.402" diaginertia="0.0000804 0.0036188 0.0036188"/>
            <geom name="link_2_tube" class="tube" fromto="0.0127 0 0.02 0.3123 0 0.02"/>
            <!-- J4 X5-1 housing at the link's output. -->
            <body name="j4_housing" pos="0.325 0 0" quat="0 1 0 0">
              <inertial pos="-0.0142 -0.0031 0.0165" mass="0.315"
                        fullinertia="0.00015 0.000255 0.000350 0.0000341 0.0000118 0.00000229"/>
              <geom name="j4_housing" class="x5_housing"/>
            </body>
            <!-- J4 output: bracket X5LightRight. -->
            <body name="bracket_2" pos="0.325 0 -0.031" quat="0 1 0 0">
              <joint name="j4" class="x5_1" axis="0 0 1"/>
              <inertial pos="0 -0.0215 0.02" mass="0.100" diaginertia="0.000144 0.000144 0.000144"/>
              <geom name="light_bracket_2" class="bracket" size="0.03 0.0215 0.003" pos="0 -0.0215 0.003"/>
              <geom name="light_bracket_2_side" class="bracket" size="0.03 0.003 0.02" pos="0 -0.043 0.02"/>
              <!-- J5 X5-1 housing on the bracket's output (0, -0.043, 0.04), turned pi/2 about x. -->
              <body name="j5_housing" pos="0 -0.043 0.04" quat="0.7071067811865476 0.7071067811865476 0 0">
                <inertial pos="-0.0142 -0.0031 0.0165" mass="0.315"
                          fullinertia="0.00015 0.000255 0.000350 0.0000341 0.0000118 0.00000229"/>
                <geom name="j5_housing" class="x5_housing"/>
              </body>
              <!-- J5 output: bracket X5LightRight. -->
              <body name="bracket_3" pos="0 -0.074 0.04" quat="0.7071067811865476 0.7071067811865476 0 0">
                <joint name="j5" class="x5_1" axis="0 0 1"/>
                <inertial pos="0 -0.0215 0.02" mass="0.100" diaginertia="0.000144 0.000144 0.000144"/>
                <geom name="light_bracket_3" class="bracket" size="0.03 0.0215 0.003" pos="0 -0.0215 0.003"/>
                <geom name="light_bracket_3_side" class="bracket" size="0.03 0.003 0.02" pos="0 -0.043 0.02"/>
                <body name="j6_housing" pos="0 -0.043 0.04" quat="0.7071067811865476 0.7071067811865476 0 0">
                  <inertial pos="-0.0142 -0.0031 0.0165" mass="0.315"
                            fullinertia="0.00015 0.000255 0.000350 0.0000341 0.0000118 0.00000229"/>
                  <geom name="j6_housing" class="x5_housing"/>
                </body>
                <!-- J6 output: HEBI's end-effector frame, with the URDF's default end effector
                     (a custom gripper of 1 g, inertia 2/5 m (0.1 m)^2). -->
                <body name="end_effector" pos="0 -0.074 0.04" quat="0.7071067811865476 0.7071067811865476 0 0">
                  <joint name="j6" class="x5_1" axis="0 0 1"/>
                  <inertial pos="0 0 0" mass="0.001" diaginertia="0.000004 0.000004 0.000004"/>
                  <geom name="output_plate" type="cylinder" size="0.02 0.002" pos="0 0 0.002" rgba="0.6 0.6 0.6 1"/>
                  <!-- Grasp point p_i: the centre of the J6 output face, HEBI's end-effector frame. -->
                  <site name="ee" size="0.01"/>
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

<!--
A 7-DoF human arm as a flexible-joint (equilibrium-point) model.

Degrees of freedom: shoulder flexion, abduction and rotation; elbow flexion; forearm
pronation; wrist flexion and deviation.  Every one is a pair of coaxial hinges in the same
body: a motor hinge `*_mu` (the neural command, with rotor armature, driven by a stiff
position servo) followed by a deflection hinge `*_delta` with stiffness K and damping.
The link angle is eta = mu + delta.  Coaxial hinges in one body keep the kinematic tree
three bodies deep (shoulder, forearm, hand), which XLA's CPU compiler needs.

Anthropometry (de Leva 1996): upper arm 0.29 m and 2.0 kg, forearm 0.26 m and 1.15 kg,
hand 0.09 m and 0.52 kg.  Relaxed stiffness (Shadmehr and Mussa-Ivaldi 1994): 15 N m/rad
at shoulder and elbow, 5 N m/rad at pronation and wrist; damping 0.1 x stiffness.  The
person carries their own arm: gravcomp="1" on its bodies (assumption A4.2).

Zero configuration: the arm hangs straight down (-z) from the shoulder, palm facing -x.
The hand site is the grasp point q.
-->
<mujoco model="human_arm">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <geom contype="0" conaffinity="0" density="0" rgba="0.9 0.75 0.6 1"/>
    <default class="motor">
      <joint armature="0.02" damping="20"/>
      <position kp="400" ctrlrange="-3.14 3.14"/>
    </default>
    <default class="motor_wrist">
      <joint armature="0.005" damping="2"/>
      <position kp="100" ctrlrange="-3.14 3.14"/>
    </default>
    <default class="deflection">
      <joint stiffness="15" damping="1.5"/>
    </default>
    <default class="deflection_wrist">
      <joint stiffness="5" damping="0.5"/>
    </default>
  </default>
  <worldbody>
    <body name="base">
      <body name="upper_arm" gravcomp="1">
        <joint name="shoulder_flexion_mu" class="motor" axis="0 1 0"/>
        <joint name="shoulder_flexion_delta" class="deflection" axis="0 1 0"/>
        <joint name="shoulder_abduction_mu" class="motor" axis="1 0 0"/>
        <joint name="shoulder_abduction_delta" class="deflection" axis="1 0 0"/>
        <joint name="shoulder_rotation_mu" class="motor" axis="0 0 1"/>
        <joint name="shoulder_rotation_delta" class="deflection" axis="0 0 1"/>
        <geom name="upper_arm" type="capsule" fromto="0 0 0 0 0 -0.29" size="0.045" mass="2.0"/>
        <body name="forearm" pos="0 0 -0.29" gravcomp="1">
          <joint name="elbow_flexion_mu" class="motor" axis="0 1 0"/>
          <joint name="elbow_flexion_delta" class="deflection" axis="0 1 0"/>
          <joint name="pronation_mu" class="motor_wrist" axis="0 0 1"/>
          <joint name="pronation_delta" class="deflection_wrist" axis="0 0 1"/>
          <geom name="forearm" type="capsule" fromto="0 0 0 0 0 -0.26" size="0.035" mass="1.15"/>
          <body name="hand" pos="0 0 -0.26" gravcomp="1">
            <joint name="wrist_flexion_mu" class="motor_wrist" axis="0 1 0"/>
            <joint name="wrist_flexion_delta" class="deflection_wrist" axis="0 1 0"/>
            <joint name="wrist_deviation_mu" class="motor_wrist" axis="1 0 0"/>
            <joint name="wrist_deviation_delta" class="deflection_wrist" axis="1 0 0"/>
            <geom name="hand" type="box" size="0.015 0.04 0.045" pos="0 0 -0.045" mass="0.52"/>
            <site name="hand" pos="0 0 -0.07" size="0.012"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="shoulder_flexion" class="motor" joint="shoulder_flexion_mu"/>
    <position name="shoulder_abduction" class="motor" joint="shoulder_abduction_mu"/>
    <position name="shoulder_rotation" class="motor" joint="shoulder_rotation_mu"/>
    <position name="elbow_flexion" class="motor" joint="elbow_flexion_mu"/>
    <position name="pronation" class="motor_wrist" joint="pronation_mu"/>
    <position name="wrist_flexion" class="motor_wrist" joint="wrist_flexion_mu"/>
    <position name="wrist_deviation" class="motor_wrist" joint="wrist_deviation_mu"/>
  </actuator>
</mujoco>

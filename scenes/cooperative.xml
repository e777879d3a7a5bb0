<mujoco model="cooperative_2arms">
  <compiler angle="radian" />
  <option timestep="0.001" iterations="1" ls_iterations="8">
    <flag contact="disable" />
  </option>
  <size nkey="1" />
  <default>
    <default class="r1_main">
      <geom contype="0" conaffinity="0" rgba="0.8 0.15 0.15 1" density="0" />
      <default class="r1_x8">
        <joint armature="0.03" damping="0.5" />
      </default>
      <default class="r1_x8_16">
        <joint armature="0.06" damping="0.5" />
      </default>
      <default class="r1_x5">
        <joint armature="0.005" damping="0.1" />
      </default>
      <default class="r1_housing">
        <geom type="box" rgba="0.15 0.15 0.15 1" />
      </default>
      <default class="r1_tube">
        <geom size="0.02 0 0" type="cylinder" rgba="0.6 0.6 0.65 1" />
      </default>
    </default>
    <default class="r2_main">
      <geom contype="0" conaffinity="0" rgba="0.8 0.15 0.15 1" density="0" />
      <default class="r2_x8">
        <joint armature="0.03" damping="0.5" />
      </default>
      <default class="r2_x8_16">
        <joint armature="0.06" damping="0.5" />
      </default>
      <default class="r2_x5">
        <joint armature="0.005" damping="0.1" />
      </default>
      <default class="r2_housing">
        <geom type="box" rgba="0.15 0.15 0.15 1" />
      </default>
      <default class="r2_tube">
        <geom size="0.02 0 0" type="cylinder" rgba="0.6 0.6 0.65 1" />
      </default>
    </default>
    <default class="load_main" />
    <default class="human_main">
      <geom contype="0" conaffinity="0" rgba="0.9 0.75 0.6 1" density="0" />
      <default class="human_motor">
        <joint armature="0.02" damping="20" />
        <general ctrlrange="-3.14 3.14" input="pos" biastype="affine" gainprm="400" biasprm="0 -400" />
      </default>
      <default class="human_motor_wrist">
        <joint armature="0.005" damping="2" />
        <general ctrlrange="-3.14 3.14" input="pos" biastype="affine" gainprm="100" biasprm="0 -100" />
      </default>
      <default class="human_deflection">
        <joint stiffness="15" damping="1.5" />
      </default>
      <default class="human_deflection_wrist">
        <joint stiffness="5" damping="0.5" />
      </default>
    </default>
  </default>
  <worldbody>
    <body name="r1_base">
      <geom name="r1_j1_housing" class="r1_housing" size="0.037 0.055 0.0225" pos="0 0 0.0225" mass="0.48" />
      <body name="r1_shoulder_bracket" pos="0 0 0.045">
        <joint name="r1_j1" class="r1_x8" />
        <geom name="r1_heavy_bracket" size="0.04 0.04 0.03" pos="0 0 0.03" type="box" contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1" mass="0.215" />
        <geom name="r1_j2_housing" class="r1_housing" size="0.037 0.0225 0.055" pos="0 -0.0225 0.06" mass="0.5" />
        <body name="r1_upper_link" pos="0 0 0.06">
          <joint name="r1_j2" class="r1_x8_16" axis="0 1 0" />
          <geom name="r1_upper_tube" class="r1_tube" size="0.02 0.1625" pos="0.1625 0.02 0" quat="0.707107 0 -0.707107 0" mass="0.402" />
          <geom name="r1_j3_housing" class="r1_housing" size="0.055 0.0225 0.037" pos="0.325 0.0425 0" mass="0.48" />
          <body name="r1_fore_link" pos="0.325 0.065 0">
            <joint name="r1_j3" class="r1_x8" axis="0 1 0" />
            <geom name="r1_fore_tube" class="r1_tube" size="0.02 0.1625" pos="0.1625 0.02 0" quat="0.707107 0 -0.707107 0" mass="0.402" />
            <geom name="r1_j4_housing" class="r1_housing" size="0.055 0.0225 0.037" pos="0.325 0.0425 0" mass="0.315" />
            <body name="r1_wrist1" pos="0.325 0.065 0">
              <joint name="r1_j4" class="r1_x5" axis="0 1 0" />
              <geom name="r1_light_bracket1" size="0.03 0.02 0.03" pos="0.03 0.02 0" type="box" contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1" mass="0.1" />
              <geom name="r1_j5_housing" class="r1_housing" size="0.055 0.037 0.0225" pos="0.06 0.02 0" mass="0.315" />
              <body name="r1_wrist2" pos="0.06 0.02 0.0225">
                <joint name="r1_j5" class="r1_x5" />
                <geom name="r1_light_bracket2" size="0.03 0.03 0.02" pos="0 0 0.03" type="box" contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1" mass="0.1" />
                <geom name="r1_j6_housing" class="r1_housing" size="0.0225 0.037 0.055" pos="0.03 0 0.05" mass="0.315" />
                <body name="r1_flange" pos="0.0525 0 0.05">
                  <joint name="r1_j6" class="r1_x5" axis="1 0 0" />
                  <geom name="r1_tool" size="0.03 0.01" pos="0.01 0 0" quat="0.707107 0 -0.707107 0" type="cylinder" contype="0" conaffinity="0" rgba="0.9 0.9 0.9 1" mass="0.05" />
                  <site name="r1_ee" size="0.01" pos="0.02 0 0" />
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <frame pos="0 0.987 0">
      <body name="r2_base">
        <geom name="r2_j1_housing" class="r2_housing" size="0.037 0.055 0.0225" pos="0 0 0.0225" mass="0.48" />
        <body name="r2_shoulder_bracket" pos="0 0 0.045">
          <joint name="r2_j1" class="r2_x8" />
          <geom name="r2_heavy_bracket" size="0.04 0.04 0.03" pos="0 0 0.03" type="box" contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1" mass="0.215" />
          <geom name="r2_j2_housing" class="r2_housing" size="0.037 0.0225 0.055" pos="0 -0.0225 0.06" mass="0.5" />
          <body name="r2_upper_link" pos="0 0 0.06">
            <joint name="r2_j2" class="r2_x8_16" axis="0 1 0" />
            <geom name="r2_upper_tube" class="r2_tube" size="0.02 0.1625" pos="0.1625 0.02 0" quat="0.707107 0 -0.707107 0" mass="0.402" />
            <geom name="r2_j3_housing" class="r2_housing" size="0.055 0.0225 0.037" pos="0.325 0.0425 0" mass="0.48" />
            <body name="r2_fore_link" pos="0.325 0.065 0">
              <joint name="r2_j3" class="r2_x8" axis="0 1 0" />
              <geom name="r2_fore_tube" class="r2_tube" size="0.02 0.1625" pos="0.1625 0.02 0" quat="0.707107 0 -0.707107 0" mass="0.402" />
              <geom name="r2_j4_housing" class="r2_housing" size="0.055 0.0225 0.037" pos="0.325 0.0425 0" mass="0.315" />
              <body name="r2_wrist1" pos="0.325 0.065 0">
                <joint name="r2_j4" class="r2_x5" axis="0 1 0" />
                <geom name="r2_light_bracket1" size="0.03 0.02 0.03" pos="0.03 0.02 0" type="box" contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1" mass="0.1" />
                <geom name="r2_j5_housing" class="r2_housing" size="0.055 0.037 0.0225" pos="0.06 0.02 0" mass="0.315" />
                <body name="r2_wrist2" pos="0.06 0.02 0.0225">
                  <joint name="r2_j5" class="r2_x5" />
                  <geom name="r2_light_bracket2" size="0.03 0.03 0.02" pos="0 0 0.03" type="box" contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1" mass="0.1" />
                  <geom name="r2_j6_housing" class="r2_housing" size="0.0225 0.037 0.055" pos="0.03 0 0.05" mass="0.315" />
                  <body name="r2_flange" pos="0.0525 0 0.05">
                    <joint name="r2_j6" class="r2_x5" axis="1 0 0" />
                    <geom name="r2_tool" size="0.03 0.01" pos="0.01 0 0" quat="0.707107 0 -0.707107 0" type="cylinder" contype="0" conaffinity="0" rgba="0.9 0.9 0.9 1" mass="0.05" />
                    <site name="r2_ee" size="0.01" pos="0.02 0 0" />
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </frame>
    <frame pos="0.42 0.4935 0.2">
      <body name="load_body">
        <inertial pos="0 0 0" mass="2.117" diaginertia="0.0297 0.0316 0.044" />
        <joint name="load_joint" type="free" />
        <geom name="load_load_box" size="0.2 0.16 0.03" type="box" contype="0" conaffinity="0" rgba="0.55 0.4 0.25 1" density="0" />
        <site name="load_grasp_1" size="0.012" pos="0 -0.145 0" quat="0.9836112309291958 0.021949416795354587 -0.0800818322748121 0.16004396155995695" rgba="0 0.6 1 1" />
        <site name="load_grasp_2" size="0.012" pos="0 0.145 0" quat="0.8591567674869374 -0.034245488302084036 -0.07564471752276657 -0.5049304626611956" rgba="0 0.6 1 1" />
        <site name="load_grasp_h" size="0.012" pos="0.153 0.145 -0.085" quat="-0.06949149287680637 0.6765172009285133 0.08504019467546522 0.728191990175092" rgba="1 0.6 0 1" />
      </body>
    </frame>
    <frame pos="0.82 0.6935 0.45" quat="0 0 0 1">
      <body name="human_base">
        <body name="human_upper_arm" gravcomp="1">
          <joint name="human_shoulder_flexion_mu" class="human_motor" axis="0 1 0" />
          <joint name="human_shoulder_flexion_delta" class="human_deflection" axis="0 1 0" />
          <joint name="human_shoulder_abduction_mu" class="human_motor" axis="1 0 0" />
          <joint name="human_shoulder_abduction_delta" class="human_deflection" axis="1 0 0" />
          <joint name="human_shoulder_rotation_mu" class="human_motor" />
          <joint name="human_shoulder_rotation_delta" class="human_deflection" />
          <geom name="human_upper_arm" size="0.045 0.145" pos="0 0 -0.145" type="capsule" contype="0" conaffinity="0" rgba="0.9 0.75 0.6 1" mass="2" />
          <body name="human_forearm" pos="0 0 -0.29" gravcomp="1">
            <joint name="human_elbow_flexion_mu" class="human_motor" axis="0 1 0" />
            <joint name="human_elbow_flexion_delta" class="human_deflection" axis="0 1 0" />
            <joint name="human_pronation_mu" class="human_motor_wrist" />
            <joint name="human_pronation_delta" class="human_deflection_wrist" />
            <geom name="human_forearm" size="0.035 0.13" pos="0 0 -0.13" type="capsule" contype="0" conaffinity="0" rgba="0.9 0.75 0.6 1" mass="1.15" />
            <body name="human_hand" pos="0 0 -0.26" gravcomp="1">
              <joint name="human_wrist_flexion_mu" class="human_motor_wrist" axis="0 1 0" />
              <joint name="human_wrist_flexion_delta" class="human_deflection_wrist" axis="0 1 0" />
              <joint name="human_wrist_deviation_mu" class="human_motor_wrist" axis="1 0 0" />
              <joint name="human_wrist_deviation_delta" class="human_deflection_wrist" axis="1 0 0" />
              <geom name="human_hand" size="0.015 0.04 0.045" pos="0 0 -0.045" type="box" contype="0" conaffinity="0" rgba="0.9 0.75 0.6 1" mass="0.52" />
              <site name="human_hand" size="0.012" pos="0 0 -0.07" />
            </body>
          </body>
        </body>
      </body>
    </frame>
  </worldbody>
  <equality>
    <weld name="weld_r1" site1="r1_ee" site2="load_grasp_1" solref="0.01" solimp="0.95 0.99" />
    <weld name="weld_r2" site1="r2_ee" site2="load_grasp_2" solref="0.01" solimp="0.95 0.99" />
    <weld name="weld_human" site1="human_hand" site2="load_grasp_h" solref="0.01" solimp="0.95 0.99" />
  </equality>
  <actuator>
    <general name="r1_j1" joint="r1_j1" ctrlrange="-20 20" forcerange="-20 20" />
    <general name="r1_j2" joint="r1_j2" ctrlrange="-38 38" forcerange="-38 38" />
    <general name="r1_j3" joint="r1_j3" ctrlrange="-20 20" forcerange="-20 20" />
    <general name="r1_j4" joint="r1_j4" ctrlrange="-2.5 2.5" forcerange="-2.5 2.5" />
    <general name="r1_j5" joint="r1_j5" ctrlrange="-2.5 2.5" forcerange="-2.5 2.5" />
    <general name="r1_j6" joint="r1_j6" ctrlrange="-2.5 2.5" forcerange="-2.5 2.5" />
    <general name="r2_j1" joint="r2_j1" ctrlrange="-20 20" forcerange="-20 20" />
    <general name="r2_j2" joint="r2_j2" ctrlrange="-38 38" forcerange="-38 38" />
    <general name="r2_j3" joint="r2_j3" ctrlrange="-20 20" forcerange="-20 20" />
    <general name="r2_j4" joint="r2_j4" ctrlrange="-2.5 2.5" forcerange="-2.5 2.5" />
    <general name="r2_j5" joint="r2_j5" ctrlrange="-2.5 2.5" forcerange="-2.5 2.5" />
    <general name="r2_j6" joint="r2_j6" ctrlrange="-2.5 2.5" forcerange="-2.5 2.5" />
    <general name="human_shoulder_flexion" class="human_motor" joint="human_shoulder_flexion_mu" />
    <general name="human_shoulder_abduction" class="human_motor" joint="human_shoulder_abduction_mu" />
    <general name="human_shoulder_rotation" class="human_motor" joint="human_shoulder_rotation_mu" />
    <general name="human_elbow_flexion" class="human_motor" joint="human_elbow_flexion_mu" />
    <general name="human_pronation" class="human_motor_wrist" joint="human_pronation_mu" />
    <general name="human_wrist_flexion" class="human_motor_wrist" joint="human_wrist_flexion_mu" />
    <general name="human_wrist_deviation" class="human_motor_wrist" joint="human_wrist_deviation_mu" />
  </actuator>
  <custom>
    <numeric name="r1_velocity_limit" size="6" data="3.14 1.57 3.14 9.4 9.4 9.4" />
    <numeric name="r2_velocity_limit" size="6" data="3.14 1.57 3.14 9.4 9.4 9.4" />
  </custom>
  <keyframe>
    <key name="grasp" qpos="0.42881459277728123 -0.8950186654308022 1.7820150017242191 -1.0532585596774258 -0.10622045731296055 -1.9155434264235827e-18 -0.9564390919912394 -0.895018665430802 1.7820150017242185 -1.0532585596774253 -0.10622045731296048 -4.411408206312109e-18 0.42 0.4935 0.2 1.0 0.0 0.0 0.0 0.2526235218203891 0.0 -0.01709058438086415 0.0 0.1720920380180873 0.0 -1.6316576415269792 0.0 2.259564321650794e-05 0.0 -0.11936327598111797 0.0 0.04727802699892645 0.0" ctrl="0 0 0 0 0 0 0 0 0 0 0 0 0.252624 -0.0170906 0.172092 -1.63166 2.25956e-05 -0.119363 0.047278" />
  </keyframe>
</mujoco>

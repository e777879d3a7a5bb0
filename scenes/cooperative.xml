<mujoco model="cooperative_2arms">
  <compiler angle="radian" />
  <option timestep="0.001" iterations="1" ls_iterations="8">
    <flag contact="disable" />
  </option>
  <size nkey="1" />
  <default>
    <default class="r1_main">
      <geom contype="0" conaffinity="0" rgba="0.82 0.06 0.06 1" density="0" />
      <default class="r1_x8_9">
        <joint armature="0.03" damping="0.5" />
      </default>
      <default class="r1_x8_16">
        <joint armature="0.06" damping="0.5" />
      </default>
      <default class="r1_x5_1">
        <joint armature="0.005" damping="0.1" />
      </default>
      <default class="r1_x8_housing">
        <geom size="0.055 0.037 0.0225" type="box" />
      </default>
      <default class="r1_x5_housing">
        <geom size="0.055 0.037 0.0155" type="box" />
      </default>
      <default class="r1_bracket">
        <geom type="box" rgba="0.96 0.945 0.871 1" />
      </default>
      <default class="r1_tube">
        <geom size="0.016 0 0" type="cylinder" rgba="0.1 0.1 0.1 1" />
      </default>
    </default>
    <default class="r2_main">
      <geom contype="0" conaffinity="0" rgba="0.82 0.06 0.06 1" density="0" />
      <default class="r2_x8_9">
        <joint armature="0.03" damping="0.5" />
      </default>
      <default class="r2_x8_16">
        <joint armature="0.06" damping="0.5" />
      </default>
      <default class="r2_x5_1">
        <joint armature="0.005" damping="0.1" />
      </default>
      <default class="r2_x8_housing">
        <geom size="0.055 0.037 0.0225" type="box" />
      </default>
      <default class="r2_x5_housing">
        <geom size="0.055 0.037 0.0155" type="box" />
      </default>
      <default class="r2_bracket">
        <geom type="box" rgba="0.96 0.945 0.871 1" />
      </default>
      <default class="r2_tube">
        <geom size="0.016 0 0" type="cylinder" rgba="0.1 0.1 0.1 1" />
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
    <geom name="r1_j1_housing" class="r1_x8_housing" pos="-0.02 0 0.0225" />
    <body name="r1_bracket_1" pos="0 0 0.045">
      <inertial pos="-0.010139860139860143 -0.04878496503496504 0.04456293706293707" quat="0.72039753452456 0.15070190980752607 -0.47788299749462226 0.4795249392230369" mass="0.715" diaginertia="0.0011089898066203778 0.0010218914310396062 0.0006838658777246388" />
      <joint name="r1_j1" class="r1_x8_9" />
      <geom name="r1_heavy_bracket" class="r1_bracket" size="0.03 0.0375 0.005" pos="0 -0.0075 0.005" />
      <geom name="r1_heavy_bracket_side" class="r1_bracket" size="0.03 0.004 0.03" pos="0 -0.0415 0.03" />
      <body name="r1_link_1" pos="0 -0.0825 0.055" quat="0.707107 0.707107 0 0">
        <inertial pos="0.24304421768707485 0.0016870748299319728 -0.004054421768707482" quat="0.4312155303408223 0.55946372345273 0.5194975895693833 0.4808074073523555" mass="0.882" diaginertia="0.00922166242850873 0.00911118119020096 0.000517295973127055" />
        <joint name="r1_j2" class="r1_x8_16" />
        <geom name="r1_link_1_tube" class="r1_tube" size="0.016 0.1498" pos="0.1625 0 0.02" quat="0.707107 0 -0.707107 0" />
        <body name="r1_link_2" pos="0.325 0 -0.045" quat="0 1 0 0">
          <inertial pos="0.22765271966527195 0.0013619246861924683 0.003964435146443515" quat="0.3853480157388025 0.6027371854735826 0.44621895916286036 0.5376833942918156" mass="0.7170000000000001" diaginertia="0.007997536354338563 0.007970982393053468 0.000346822654281615" />
          <joint name="r1_j3" class="r1_x8_9" />
          <geom name="r1_link_2_tube" class="r1_tube" size="0.016 0.1498" pos="0.1625 0 0.02" quat="0.707107 0 -0.707107 0" />
          <body name="r1_bracket_2" pos="0.325 0 -0.031" quat="0 1 0 0">
            <inertial pos="-0.01077831325301205 -0.05034337349397589 0.03282771084337349" quat="0.08514607716104602 0.6894287705865954 0.4787810129812844 0.5368490080461731" mass="0.41500000000000004" diaginertia="0.0005741462253819918 0.0005322566326848234 0.00037377485277656584" />
            <joint name="r1_j4" class="r1_x5_1" />
            <geom name="r1_light_bracket_2" class="r1_bracket" size="0.03 0.0215 0.003" pos="0 -0.0215 0.003" />
            <geom name="r1_light_bracket_2_side" class="r1_bracket" size="0.03 0.003 0.02" pos="0 -0.043 0.02" />
            <body name="r1_bracket_3" pos="0 -0.074 0.04" quat="0.707107 0.707107 0 0">
              <inertial pos="-0.01077831325301205 -0.05034337349397589 0.03282771084337349" quat="0.08514607716104602 0.6894287705865954 0.4787810129812844 0.5368490080461731" mass="0.41500000000000004" diaginertia="0.0005741462253819918 0.0005322566326848234 0.00037377485277656584" />
              <joint name="r1_j5" class="r1_x5_1" />
              <geom name="r1_light_bracket_3" class="r1_bracket" size="0.03 0.0215 0.003" pos="0 -0.0215 0.003" />
              <geom name="r1_light_bracket_3_side" class="r1_bracket" size="0.03 0.003 0.02" pos="0 -0.043 0.02" />
              <body name="r1_end_effector" pos="0 -0.074 0.04" quat="0.707107 0.707107 0 0">
                <inertial pos="0.0 0.0 0.0" mass="0.001" diaginertia="4e-06 4e-06 4e-06" quat="1.0 0.0 0.0 0.0" />
                <joint name="r1_j6" class="r1_x5_1" />
                <geom name="r1_output_plate" size="0.02 0.002" pos="0 0 0.002" type="cylinder" contype="0" conaffinity="0" rgba="0.6 0.6 0.6 1" density="0" />
                <site name="r1_ee" size="0.01" />
              </body>
              <frame pos="0 -0.043 0.04" quat="0.707107 0.707107 0 0">
                <geom name="r1_j6_housing" class="r1_x5_housing" pos="-0.02 0 0.0155" />
              </frame>
            </body>
            <frame pos="0 -0.043 0.04" quat="0.707107 0.707107 0 0">
              <geom name="r1_j5_housing" class="r1_x5_housing" pos="-0.02 0 0.0155" />
            </frame>
          </body>
          <frame pos="0.325 0 0" quat="0 1 0 0">
            <geom name="r1_j4_housing" class="r1_x5_housing" pos="-0.02 0 0.0155" />
          </frame>
        </body>
        <frame pos="0.325 0 0" quat="0 1 0 0">
          <geom name="r1_j3_housing" class="r1_x8_housing" pos="-0.02 0 0.0225" />
        </frame>
      </body>
      <frame pos="0 -0.0375 0.055" quat="0.707107 0.707107 0 0">
        <geom name="r1_j2_housing" class="r1_x8_housing" pos="-0.02 0 0.0225" />
      </frame>
    </body>
    <frame pos="0 0.987 0">
      <geom name="r2_j1_housing" class="r2_x8_housing" pos="-0.02 0 0.0225" />
      <body name="r2_bracket_1" pos="0 0 0.045">
        <inertial pos="-0.010139860139860143 -0.04878496503496504 0.04456293706293707" quat="0.72039753452456 0.15070190980752607 -0.47788299749462226 0.4795249392230369" mass="0.715" diaginertia="0.0011089898066203778 0.0010218914310396062 0.0006838658777246388" />
        <joint name="r2_j1" class="r2_x8_9" />
        <geom name="r2_heavy_bracket" class="r2_bracket" size="0.03 0.0375 0.005" pos="0 -0.0075 0.005" />
        <geom name="r2_heavy_bracket_side" class="r2_bracket" size="0.03 0.004 0.03" pos="0 -0.0415 0.03" />
        <body name="r2_link_1" pos="0 -0.0825 0.055" quat="0.707107 0.707107 0 0">
          <inertial pos="0.24304421768707485 0.0016870748299319728 -0.004054421768707482" quat="0.4312155303408223 0.55946372345273 0.5194975895693833 0.4808074073523555" mass="0.882" diaginertia="0.00922166242850873 0.00911118119020096 0.000517295973127055" />
          <joint name="r2_j2" class="r2_x8_16" />
          <geom name="r2_link_1_tube" class="r2_tube" size="0.016 0.1498" pos="0.1625 0 0.02" quat="0.707107 0 -0.707107 0" />
          <body name="r2_link_2" pos="0.325 0 -0.045" quat="0 1 0 0">
            <inertial pos="0.22765271966527195 0.0013619246861924683 0.003964435146443515" quat="0.3853480157388025 0.6027371854735826 0.44621895916286036 0.5376833942918156" mass="0.7170000000000001" diaginertia="0.007997536354338563 0.007970982393053468 0.000346822654281615" />
            <joint name="r2_j3" class="r2_x8_9" />
            <geom name="r2_link_2_tube" class="r2_tube" size="0.016 0.1498" pos="0.1625 0 0.02" quat="0.707107 0 -0.707107 0" />
            <body name="r2_bracket_2" pos="0.325 0 -0.031" quat="0 1 0 0">
              <inertial pos="-0.01077831325301205 -0.05034337349397589 0.03282771084337349" quat="0.08514607716104602 0.6894287705865954 0.4787810129812844 0.5368490080461731" mass="0.41500000000000004" diaginertia="0.0005741462253819918 0.0005322566326848234 0.00037377485277656584" />
              <joint name="r2_j4" class="r2_x5_1" />
              <geom name="r2_light_bracket_2" class="r2_bracket" size="0.03 0.0215 0.003" pos="0 -0.0215 0.003" />
              <geom name="r2_light_bracket_2_side" class="r2_bracket" size="0.03 0.003 0.02" pos="0 -0.043 0.02" />
              <body name="r2_bracket_3" pos="0 -0.074 0.04" quat="0.707107 0.707107 0 0">
                <inertial pos="-0.01077831325301205 -0.05034337349397589 0.03282771084337349" quat="0.08514607716104602 0.6894287705865954 0.4787810129812844 0.5368490080461731" mass="0.41500000000000004" diaginertia="0.0005741462253819918 0.0005322566326848234 0.00037377485277656584" />
                <joint name="r2_j5" class="r2_x5_1" />
                <geom name="r2_light_bracket_3" class="r2_bracket" size="0.03 0.0215 0.003" pos="0 -0.0215 0.003" />
                <geom name="r2_light_bracket_3_side" class="r2_bracket" size="0.03 0.003 0.02" pos="0 -0.043 0.02" />
                <body name="r2_end_effector" pos="0 -0.074 0.04" quat="0.707107 0.707107 0 0">
                  <inertial pos="0.0 0.0 0.0" mass="0.001" diaginertia="4e-06 4e-06 4e-06" quat="1.0 0.0 0.0 0.0" />
                  <joint name="r2_j6" class="r2_x5_1" />
                  <geom name="r2_output_plate" size="0.02 0.002" pos="0 0 0.002" type="cylinder" contype="0" conaffinity="0" rgba="0.6 0.6 0.6 1" density="0" />
                  <site name="r2_ee" size="0.01" />
                </body>
                <frame pos="0 -0.043 0.04" quat="0.707107 0.707107 0 0">
                  <geom name="r2_j6_housing" class="r2_x5_housing" pos="-0.02 0 0.0155" />
                </frame>
              </body>
              <frame pos="0 -0.043 0.04" quat="0.707107 0.707107 0 0">
                <geom name="r2_j5_housing" class="r2_x5_housing" pos="-0.02 0 0.0155" />
              </frame>
            </body>
            <frame pos="0.325 0 0" quat="0 1 0 0">
              <geom name="r2_j4_housing" class="r2_x5_housing" pos="-0.02 0 0.0155" />
            </frame>
          </body>
          <frame pos="0.325 0 0" quat="0 1 0 0">
            <geom name="r2_j3_housing" class="r2_x8_housing" pos="-0.02 0 0.0225" />
          </frame>
        </body>
        <frame pos="0 -0.0375 0.055" quat="0.707107 0.707107 0 0">
          <geom name="r2_j2_housing" class="r2_x8_housing" pos="-0.02 0 0.0225" />
        </frame>
      </body>
    </frame>
    <frame pos="0.42 0.4935 0.2">
      <body name="load_body">
        <inertial pos="0.0 0.0 0.0" mass="2.117" diaginertia="0.0297 0.0316 0.044" quat="1.0 0.0 0.0 0.0" />
        <joint name="load_joint" type="free" />
        <geom name="load_load_box" size="0.2 0.16 0.03" type="box" contype="0" conaffinity="0" rgba="0.55 0.4 0.25 1" density="0" />
        <site name="load_grasp_1" size="0.012" pos="0 -0.145 0" quat="0.9088967789933433 -0.2666731270817168 0.058594133143039746 -0.31521233476689997" rgba="0 0.6 1 1" />
        <site name="load_grasp_2" size="0.012" pos="0 0.145 0" quat="-0.49817857117179587 0.16780805403849672 -0.21537940046842596 0.8229643261277506" rgba="0 0.6 1 1" />
        <site name="load_grasp_h" size="0.012" pos="0.153 0.145 -0.085" quat="-0.06949149287680637 0.6765172009285133 0.08504019467546522 0.728191990175092" rgba="1 0.6 0 1" />
      </body>
    </frame>
    <frame pos="0.82 0.6935 0.45" quat="0 0 0 1">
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
    <numeric name="r1_velocity_limit" size="6" data="3.142 1.571 3.142 9.425 9.425 9.425" />
    <numeric name="r2_velocity_limit" size="6" data="3.142 1.571 3.142 9.425 9.425 9.425" />
  </custom>
  <keyframe>
    <key name="grasp" qpos="0.8827855794979881 1.1216638444537177 1.7700254652040934 1.670320373342181 1.498522658474319 0.0 -0.5024681052705328 1.1216638444537177 1.7700254652040934 1.6703203733421812 1.4985226584743192 0.0 0.42 0.4935 0.2 1.0 0.0 0.0 0.0 0.2526235218203891 0.0 -0.01709058438086415 0.0 0.1720920380180873 0.0 -1.6316576415269792 0.0 2.259564321650794e-05 0.0 -0.11936327598111797 0.0 0.04727802699892645 0.0" ctrl="0 0 0 0 0 0 0 0 0 0 0 0 0.252624 -0.0170906 0.172092 -1.63166 2.25956e-05 -0.119363 0.047278" />
  </keyframe>
</mujoco>

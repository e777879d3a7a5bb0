<!--
The shared rigid load of the paper's experiment: 2.117 kg with principal moments of inertia
diag(0.0297, 0.0316, 0.0440) kg m^2 about its centre of gravity, in its body frame {B}.
The body frame sits at the centre of gravity, so s (the load position) is the body origin.

Grasp sites, positions in {B} (m):
  grasp_1 = r1 = [0, -0.145, 0]       robot 1
  grasp_2 = r2 = [0,  0.145, 0]       robot 2
  grasp_h = rH = [0.153, 0.145, -0.085]  the human hand
Their orientations are set by the scene builder so that each weld is satisfied in the
initial grasp configuration.  The visual box is massless: the inertial element is the load.
-->
<mujoco model="load">
  <compiler angle="radian"/>
  <worldbody>
    <body name="body">
      <freejoint name="joint"/>
      <inertial pos="0 0 0" mass="2.117" diaginertia="0.0297 0.0316 0.0440"/>
      <geom name="load_box" type="box" size="0.2 0.16 0.03" contype="0" conaffinity="0" density="0" rgba="0.55 0.4 0.25 1"/>
      <site name="grasp_1" pos="0 -0.145 0" size="0.012" rgba="0 0.6 1 1"/>
      <site name="grasp_2" pos="0 0.145 0" size="0.012" rgba="0 0.6 1 1"/>
      <site name="grasp_h" pos="0.153 0.145 -0.085" size="0.012" rgba="1 0.6 0 1"/>
    </body>
  </worldbody>
</mujoco>

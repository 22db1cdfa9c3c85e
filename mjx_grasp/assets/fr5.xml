<!--
  FAIRINO FR5 with a two-finger parallel gripper, a table, a small movable target cylinder and a
  large obstacle cylinder standing in contact with it (the scene of the DWL-PPO paper, Fig. 2).

  Kinematics and inertials: FR5 v6 URDF (see docs/model.md). Every joint sits at its body origin.
  Collision: primitives only (capsule, cylinder, plane), all geoms have contype = conaffinity = 0
  and the active pairs are listed explicitly in <contact>, so the pair set is small and MJX
  (impl="jax" and impl="warp") accepts every pair.

  Actuation: position servos on the six arm joints, kp / kv below, force limited to the joint
  efforts (150 N m for J1-J3, 28 N m for J4-J6); the arm is gravity compensated (body gravcomp),
  as the FR5 controller does. Each finger has a position servo limited to a 20 N grip; the env
  drives both fingers from one open/close command.

  Gripper: a parallel gripper with the Robotiq 2F-85's fingertip pads (a flat face 22 mm wide
  and 37.5 mm long, 85 mm stroke). MJX impl="jax" has no box-cylinder collision, so each flat
  face is two capsules along its upper and lower edges: a cylinder between the faces touches
  each pad at two points 33.5 mm apart, and cannot pivot about the closing axis. Every pair
  states its contact parameters through a pair class; docs/model.md gives each value's reason.
-->
<mujoco model="fr5_grasp">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.004" integrator="implicitfast" iterations="20" ls_iterations="10"/>

  <default>
    <geom contype="0" conaffinity="0" friction="1.0 0.005 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"/>
    <joint armature="0.1" damping="1"/>
    <default class="arm_link">
      <geom type="capsule" rgba="0.85 0.85 0.88 1" density="0"/>
    </default>
    <default class="big_joint">
      <joint armature="0.1" damping="2"/>
      <position kp="2000" kv="200" forcerange="-150 150"/>
    </default>
    <default class="small_joint">
      <joint armature="0.05" damping="0.5"/>
      <position kp="300" kv="15" forcerange="-28 28"/>
    </default>
    <default class="finger">
      <joint type="slide" range="0 0.04" armature="0.1" damping="110"/>
      <geom type="capsule" size="0.005" rgba="0.15 0.15 0.15 1" density="0"/>
      <position kp="2000" kv="20" ctrlrange="0 0.04" forcerange="-20 20"/>
      <default class="pad">
        <geom size="0.002" rgba="0.25 0.25 0.25 1"/>
      </default>
    </default>
    <!-- contact parameters of the explicit pairs (docs/model.md) -->
    <pair condim="3" friction="1 1 0.005 0.0001 0.0001" solref="0.008 1" solimp="0.95 0.99 0.001"/>
    <default class="grip">
      <pair condim="4" friction="1 1 0.01 0.0001 0.0001" solref="0.008 1" solimp="0.95 0.99 0.001"/>
    </default>
    <default class="target_world">
      <pair condim="3" friction="0.5 0.5 0.005 0.0001 0.0001" solref="0.02 1" solimp="0.9 0.95 0.001"/>
    </default>
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.42 0.30" rgb2="0.50 0.38 0.27" width="256" height="256"/>
    <material name="table" texture="grid" texrepeat="8 8" reflectance="0.05"/>
  </asset>

  <worldbody>
    <light pos="0.4 -0.6 1.6" dir="-0.2 0.4 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="table" type="plane" size="1.2 1.2 0.05" material="table"/>
    <camera name="front" pos="0.3 -1.65 0.95" xyaxes="1 0 0 0 0.447 0.894"/>

    <body name="base_link" pos="0 0 0">
      <inertial pos="-0.00032 -0.0003 0.04246" mass="1.6185" diaginertia="0.0030836 0.0030825 0.0045209"/>
      <geom name="base_col" class="arm_link" fromto="0 0 0.02 0 0 0.09" size="0.07"/>

      <body name="j1_Link" pos="0 0 0" gravcomp="1">
        <inertial pos="0 -0.00409 0.14629" mass="4.3771" diaginertia="0.010731 0.010408 0.0081793"/>
        <joint name="j1" class="big_joint" axis="0 0 1" range="-3.0543 3.0543"/>
        <geom name="j1_col" class="arm_link" fromto="0 0 0.10 0 0 0.152" size="0.065"/>

        <body name="j2_Link" pos="0 0 0.152" euler="1.5708 0 0" gravcomp="1">
          <inertial pos="-0.2125 0 0.1346" mass="14.458" diaginertia="0.028392 0.4559 0.44974"/>
          <joint name="j2" class="big_joint" axis="0 0 1" range="-4.6251 1.4835"/>
          <geom name="j2_housing" class="arm_link" fromto="0 0 0.02 0 0 0.135" size="0.062"/>
          <geom name="j2_upper" class="arm_link" fromto="-0.06 0 0.135 -0.37 0 0.135" size="0.055"/>

          <body name="j3_Link" pos="-0.425 0 0" gravcomp="1">
            <inertial pos="-0.18793 0 0.0066357" mass="7.6737" diaginertia="0.0085096 0.16971 0.16854"/>
            <joint name="j3" class="big_joint" axis="0 0 1" range="-2.8274 2.8274"/>
            <geom name="j3_elbow" class="arm_link" fromto="0 0 0.0 0 0 0.135" size="0.055"/>
            <geom name="j3_fore" class="arm_link" fromto="-0.06 0 0 -0.35 0 0" size="0.045"/>

            <body name="j4_Link" pos="-0.39501 0 0" gravcomp="1">
              <inertial pos="0 -0.003754 0.097155" mass="1.6266" diaginertia="0.00216 0.0015455 0.0019902"/>
              <joint name="j4" class="small_joint" axis="0 0 1" range="-4.6251 1.4835"/>
              <geom name="j4_col" class="arm_link" fromto="0 0 -0.03 0 0 0.07" size="0.045"/>

              <body name="j5_Link" pos="0 0 0.1021" euler="1.5708 0 0" gravcomp="1">
                <inertial pos="0 0.0038617 0.098257" mass="1.5812" diaginertia="0.0020612 0.0014477 0.0019573"/>
                <joint name="j5" class="small_joint" axis="0 0 1" range="-3.0543 3.0543"/>
                <geom name="j5_col" class="arm_link" fromto="0 0 0.035 0 0 0.07" size="0.045"/>

                <body name="j6_Link" pos="0 0 0.102" euler="-1.5708 0 0" gravcomp="1">
                  <inertial pos="0.0000775 0.0000178 0.076122" mass="0.52542" diaginertia="0.00027721 0.00027839 0.00041605"/>
                  <joint name="j6" class="small_joint" axis="0 0 1" range="-3.0543 3.0543"/>
                  <geom name="j6_col" class="arm_link" fromto="0 0 0.035 0 0 0.08" size="0.04"/>
                  <site name="flange" pos="0 0 0.1" size="0.005" rgba="0 0 1 1"/>

                  <body name="gripper_base" pos="0 0 0.12" euler="0 0 3.14159" gravcomp="1">
                    <inertial pos="0 0 0.03" mass="0.8" diaginertia="0.0012 0.0012 0.0008"/>
                    <geom name="adapter_col" class="arm_link" fromto="0 0 -0.018 0 0 0.005" size="0.035" rgba="0.3 0.3 0.3 1"/>
                    <geom name="palm_col" class="arm_link" fromto="0 -0.05 0.035 0 0.05 0.035" size="0.02" rgba="0.3 0.3 0.3 1"/>
                    <site name="tcp" pos="0 0 0.15" size="0.006" rgba="1 0 1 0.6"/>

                    <body name="finger_left" pos="0 0.012 0.06" gravcomp="1">
                      <inertial pos="0 0 0.05" mass="0.06" diaginertia="0.00005 0.00005 0.00001"/>
                      <joint name="finger_left" class="finger" axis="0 1 0"/>
                      <geom name="finger_left" class="finger" fromto="0 0.003 0.005 0 0.003 0.068"/>
                      <geom name="pad_left_upper" class="pad" fromto="-0.009 -0.008 0.07325 0.009 -0.008 0.07325"/>
                      <geom name="pad_left_lower" class="pad" fromto="-0.009 -0.008 0.10675 0.009 -0.008 0.10675"/>
                    </body>
                    <body name="finger_right" pos="0 -0.012 0.06" gravcomp="1">
                      <inertial pos="0 0 0.05" mass="0.06" diaginertia="0.00005 0.00005 0.00001"/>
                      <joint name="finger_right" class="finger" axis="0 -1 0"/>
                      <geom name="finger_right" class="finger" fromto="0 -0.003 0.005 0 -0.003 0.068"/>
                      <geom name="pad_right_upper" class="pad" fromto="-0.009 0.008 0.07325 0.009 0.008 0.07325"/>
                      <geom name="pad_right_lower" class="pad" fromto="-0.009 0.008 0.10675 0.009 0.008 0.10675"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <body name="obstacle" mocap="true" pos="0.55 0 0.06">
      <geom name="obstacle" type="cylinder" size="0.05 0.06" rgba="0.85 0.1 0.1 1"/>
    </body>

    <body name="target" pos="0.48 0 0.04">
      <freejoint name="target"/>
      <inertial pos="0 0 0" mass="0.1" diaginertia="0.00005 0.00005 0.00002"/>
      <geom name="target" type="cylinder" size="0.02 0.04" rgba="0.95 0.85 0.1 1"/>
    </body>
  </worldbody>

  <contact>
    <!-- robot vs table (the pads' lower edges reach the table before their upper ones) -->
    <pair geom1="j2_upper" geom2="table"/>
    <pair geom1="j3_elbow" geom2="table"/>
    <pair geom1="j3_fore" geom2="table"/>
    <pair geom1="j4_col" geom2="table"/>
    <pair geom1="j5_col" geom2="table"/>
    <pair geom1="j6_col" geom2="table"/>
    <pair geom1="adapter_col" geom2="table"/>
    <pair geom1="palm_col" geom2="table"/>
    <pair geom1="finger_left" geom2="table"/>
    <pair geom1="finger_right" geom2="table"/>
    <pair geom1="pad_left_lower" geom2="table"/>
    <pair geom1="pad_right_lower" geom2="table"/>
    <!-- robot vs obstacle -->
    <pair geom1="j2_upper" geom2="obstacle"/>
    <pair geom1="j3_elbow" geom2="obstacle"/>
    <pair geom1="j3_fore" geom2="obstacle"/>
    <pair geom1="j4_col" geom2="obstacle"/>
    <pair geom1="j5_col" geom2="obstacle"/>
    <pair geom1="j6_col" geom2="obstacle"/>
    <pair geom1="adapter_col" geom2="obstacle"/>
    <pair geom1="palm_col" geom2="obstacle"/>
    <pair geom1="finger_left" geom2="obstacle"/>
    <pair geom1="finger_right" geom2="obstacle"/>
    <pair geom1="pad_left_upper" geom2="obstacle"/>
    <pair geom1="pad_left_lower" geom2="obstacle"/>
    <pair geom1="pad_right_upper" geom2="obstacle"/>
    <pair geom1="pad_right_lower" geom2="obstacle"/>
    <!-- robot vs target: the pads may touch it (class grip), nothing else may -->
    <pair geom1="j3_fore" geom2="target"/>
    <pair geom1="j4_col" geom2="target"/>
    <pair geom1="j5_col" geom2="target"/>
    <pair geom1="j6_col" geom2="target"/>
    <pair geom1="adapter_col" geom2="target"/>
    <pair geom1="palm_col" geom2="target"/>
    <pair geom1="finger_left" geom2="target"/>
    <pair geom1="finger_right" geom2="target"/>
    <pair class="grip" geom1="pad_left_upper" geom2="target"/>
    <pair class="grip" geom1="pad_left_lower" geom2="target"/>
    <pair class="grip" geom1="pad_right_upper" geom2="target"/>
    <pair class="grip" geom1="pad_right_lower" geom2="target"/>
    <!-- target vs the world -->
    <pair class="target_world" geom1="target" geom2="table"/>
    <pair class="target_world" geom1="target" geom2="obstacle"/>
    <!-- self-collision: non-adjacent links that can meet -->
    <pair geom1="j3_fore" geom2="base_col"/>
    <pair geom1="j3_fore" geom2="j1_col"/>
    <pair geom1="j4_col" geom2="base_col"/>
    <pair geom1="j4_col" geom2="j1_col"/>
    <pair geom1="j4_col" geom2="j2_upper"/>
    <pair geom1="j5_col" geom2="j2_upper"/>
    <pair geom1="j6_col" geom2="j2_upper"/>
    <pair geom1="j6_col" geom2="j3_fore"/>
    <pair geom1="palm_col" geom2="base_col"/>
    <pair geom1="palm_col" geom2="j1_col"/>
    <pair geom1="palm_col" geom2="j2_upper"/>
    <pair geom1="palm_col" geom2="j3_fore"/>
    <pair geom1="finger_left" geom2="j2_upper"/>
    <pair geom1="finger_right" geom2="j2_upper"/>
    <pair geom1="finger_left" geom2="j3_fore"/>
    <pair geom1="finger_right" geom2="j3_fore"/>
  </contact>

  <actuator>
    <position name="a1" joint="j1" class="big_joint" ctrlrange="-3.0543 3.0543"/>
    <position name="a2" joint="j2" class="big_joint" ctrlrange="-4.6251 1.4835"/>
    <position name="a3" joint="j3" class="big_joint" ctrlrange="-2.8274 2.8274"/>
    <position name="a4" joint="j4" class="small_joint" ctrlrange="-4.6251 1.4835"/>
    <position name="a5" joint="j5" class="small_joint" ctrlrange="-3.0543 3.0543"/>
    <position name="a6" joint="j6" class="small_joint" ctrlrange="-3.0543 3.0543"/>
    <position name="finger_left" joint="finger_left" class="finger"/>
    <position name="finger_right" joint="finger_right" class="finger"/>
  </actuator>

  <sensor>
    <!-- one contact sensor per robot pair; mjx_grasp.scene groups them into the cost terms -->
    <contact name="touch_j2_upper_table" geom1="j2_upper" geom2="table" data="found" num="1"/>
    <contact name="touch_j3_elbow_table" geom1="j3_elbow" geom2="table" data="found" num="1"/>
    <contact name="touch_j3_fore_table" geom1="j3_fore" geom2="table" data="found" num="1"/>
    <contact name="touch_j4_col_table" geom1="j4_col" geom2="table" data="found" num="1"/>
    <contact name="touch_j5_col_table" geom1="j5_col" geom2="table" data="found" num="1"/>
    <contact name="touch_j6_col_table" geom1="j6_col" geom2="table" data="found" num="1"/>
    <contact name="touch_adapter_col_table" geom1="adapter_col" geom2="table" data="found" num="1"/>
    <contact name="touch_palm_col_table" geom1="palm_col" geom2="table" data="found" num="1"/>
    <contact name="touch_finger_left_table" geom1="finger_left" geom2="table" data="found" num="1"/>
    <contact name="touch_finger_right_table" geom1="finger_right" geom2="table" data="found" num="1"/>
    <contact name="touch_pad_left_lower_table" geom1="pad_left_lower" geom2="table" data="found" num="1"/>
    <contact name="touch_pad_right_lower_table" geom1="pad_right_lower" geom2="table" data="found" num="1"/>
    <contact name="touch_j2_upper_obstacle" geom1="j2_upper" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_j3_elbow_obstacle" geom1="j3_elbow" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_j3_fore_obstacle" geom1="j3_fore" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_j4_col_obstacle" geom1="j4_col" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_j5_col_obstacle" geom1="j5_col" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_j6_col_obstacle" geom1="j6_col" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_adapter_col_obstacle" geom1="adapter_col" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_palm_col_obstacle" geom1="palm_col" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_finger_left_obstacle" geom1="finger_left" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_finger_right_obstacle" geom1="finger_right" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_pad_left_upper_obstacle" geom1="pad_left_upper" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_pad_left_lower_obstacle" geom1="pad_left_lower" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_pad_right_upper_obstacle" geom1="pad_right_upper" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_pad_right_lower_obstacle" geom1="pad_right_lower" geom2="obstacle" data="found" num="1"/>
    <contact name="touch_j3_fore_target" geom1="j3_fore" geom2="target" data="found" num="1"/>
    <contact name="touch_j4_col_target" geom1="j4_col" geom2="target" data="found" num="1"/>
    <contact name="touch_j5_col_target" geom1="j5_col" geom2="target" data="found" num="1"/>
    <contact name="touch_j6_col_target" geom1="j6_col" geom2="target" data="found" num="1"/>
    <contact name="touch_adapter_col_target" geom1="adapter_col" geom2="target" data="found" num="1"/>
    <contact name="touch_palm_col_target" geom1="palm_col" geom2="target" data="found" num="1"/>
    <contact name="touch_finger_left_target" geom1="finger_left" geom2="target" data="found" num="1"/>
    <contact name="touch_finger_right_target" geom1="finger_right" geom2="target" data="found" num="1"/>
    <contact name="touch_pad_left_upper_target" geom1="pad_left_upper" geom2="target" data="found" num="1"/>
    <contact name="touch_pad_left_lower_target" geom1="pad_left_lower" geom2="target" data="found" num="1"/>
    <contact name="touch_pad_right_upper_target" geom1="pad_right_upper" geom2="target" data="found" num="1"/>
    <contact name="touch_pad_right_lower_target" geom1="pad_right_lower" geom2="target" data="found" num="1"/>
    <contact name="touch_j3_fore_base_col" geom1="j3_fore" geom2="base_col" data="found" num="1"/>
    <contact name="touch_j3_fore_j1_col" geom1="j3_fore" geom2="j1_col" data="found" num="1"/>
    <contact name="touch_j4_col_base_col" geom1="j4_col" geom2="base_col" data="found" num="1"/>
    <contact name="touch_j4_col_j1_col" geom1="j4_col" geom2="j1_col" data="found" num="1"/>
    <contact name="touch_j4_col_j2_upper" geom1="j4_col" geom2="j2_upper" data="found" num="1"/>
    <contact name="touch_j5_col_j2_upper" geom1="j5_col" geom2="j2_upper" data="found" num="1"/>
    <contact name="touch_j6_col_j2_upper" geom1="j6_col" geom2="j2_upper" data="found" num="1"/>
    <contact name="touch_j6_col_j3_fore" geom1="j6_col" geom2="j3_fore" data="found" num="1"/>
    <contact name="touch_palm_col_base_col" geom1="palm_col" geom2="base_col" data="found" num="1"/>
    <contact name="touch_palm_col_j1_col" geom1="palm_col" geom2="j1_col" data="found" num="1"/>
    <contact name="touch_palm_col_j2_upper" geom1="palm_col" geom2="j2_upper" data="found" num="1"/>
    <contact name="touch_palm_col_j3_fore" geom1="palm_col" geom2="j3_fore" data="found" num="1"/>
    <contact name="touch_finger_left_j2_upper" geom1="finger_left" geom2="j2_upper" data="found" num="1"/>
    <contact name="touch_finger_right_j2_upper" geom1="finger_right" geom2="j2_upper" data="found" num="1"/>
    <contact name="touch_finger_left_j3_fore" geom1="finger_left" geom2="j3_fore" data="found" num="1"/>
    <contact name="touch_finger_right_j3_fore" geom1="finger_right" geom2="j3_fore" data="found" num="1"/>
  </sensor>
</mujoco>

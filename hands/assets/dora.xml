<!--
DoraHand, 3 fingers, 8 DoF (paper Fig. 11a), written for gpis-grasp with primitive geoms.

Kinematics: joint origins and frame rotations are the numbers of the maker's URDF (dorabot/DoraHand,
dorahand_3f.urdf, BSD-2-Clause); `euler` with eulerseq="XYZ" (fixed axes) is the URDF `rpy`, so each
body line can be checked against the URDF joint it comes from. Joint axes and signs are the URDF's:
positive flexion closes a finger toward the opposing one, positive rotation ("back" joints) turns the
flexion plane of the two rotating fingers toward each other.

Frames: the palm frame is the URDF base_link frame. Fingers stand along +x (the approach axis); the
two rotating fingers (left at z = +0.04, right at z = -0.04) sit at y = -0.0485, the fixed opposing
("middle") finger at y = +0.0485, z = 0. At q = 0 the three fingertips reach x = 0.2333 m, as the
URDF meshes do.

Geoms: boxes with the URDF mesh extents (README of the reference copy): palm 0.111 x 0.147 x 0.162,
back link 0.028 x 0.032 x 0.084, middle link 0.023 x 0.077 x 0.031, front link 0.023 x 0.063 x
0.030 m. The palm box spans x = 0 .. 0.111 (base_link origin taken on the palm's back face: the
reference gives the mesh extents, not their placement), centred on the fingers in y and z; the
back links stand about 30 mm out of it. The front (distal) link box is offset 6 mm toward its pad,
as the URDF inertial centre is, and its pad face is flat (the real pads carry planar tactile
sensors). Masses are the URDF masses; inertias follow from the boxes.

Joint limits: the URDF's +-1.5708 are exporter defaults, not hardware data. Chosen here:
  rotation ("back") joints  [-0.5236, 1.5708]: up to 90 deg inward, where the two rotating fingers
      face each other (lateral pinch), 30 deg outward; turning further out only points the pads away
      from the opposing finger, which a precision grasp never uses.
  proximal flexion ("middle") [-0.5236, 1.5708]: 30 deg outward, so the hand opens to about 160 mm
      between opposing pads (62 mm at q = 0, too small for the larger YCB objects), to 90 deg, the
      middle link then perpendicular to the palm.
  distal flexion ("front")  [-0.1745, 1.5708]: 10 deg of hyperextension to 90 deg; beyond that the
      23 mm thick links fold into each other.

Contacts: every link geom has contype=2 conaffinity=1, so links collide with objects of MuJoCo's
default contype=conaffinity=1 but not with each other (no self-collision in physics checks).
Actuators: one position servo per joint (kp = 2 N m/rad, force limit 1 N m: assumed, the URDF gives
none), ctrlrange = joint range. Joint damping 0.1 N m s/rad and armature 1e-3 kg m^2 (reflected servo
inertia) keep the servos well damped at the 2 ms time step.
-->
<mujoco model="dora">
  <compiler angle="radian" eulerseq="XYZ" autolimits="true"/>
  <visual>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
  </visual>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <default>
    <default class="dora">
      <joint type="hinge" limited="true" damping="0.1" armature="0.001"/>
      <geom type="box" contype="2" conaffinity="1" condim="4" friction="1 0.01 0.001" rgba="0.79 0.82 0.93 1"/>
      <site type="sphere" size="0.003" rgba="1 0.2 0.2 1"/>
      <position kp="2.0" forcerange="-1 1"/>
      <default class="rotation">
        <joint range="-0.5236 1.5708"/>
        <position ctrlrange="-0.5236 1.5708"/>
      </default>
      <default class="proximal">
        <joint range="-0.5236 1.5708"/>
        <position ctrlrange="-0.5236 1.5708"/>
      </default>
      <default class="distal">
        <joint range="-0.1745 1.5708"/>
        <position ctrlrange="-0.1745 1.5708"/>
      </default>
      <default class="back_link">
        <geom size="0.014 0.016 0.042" pos="0 0 0.032" mass="0.01289"/>
      </default>
      <default class="middle_link">
        <geom size="0.0115 0.0385 0.0155" pos="0 -0.0275 0" mass="0.00939"/>
      </default>
      <default class="pad">
        <geom rgba="0.35 0.35 0.4 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="palm" childclass="dora">
      <geom name="palm" size="0.0555 0.0735 0.081" pos="0.0555 0 0" mass="0.2429"/>

      <!-- left rotating finger: URDF finger_left_back_joint / _middle_joint / _front_joint -->
      <body name="finger_left_back_link" pos="0.0658 -0.0485 0.04" euler="-1.5708 0 -1.5708">
        <joint name="finger_left_back_joint" class="rotation" axis="0 0 -1"/>
        <geom name="finger_left_back" class="back_link"/>
        <body name="finger_left_middle_link" pos="0 0 0.06025" euler="-1.5707963267949 0 0">
          <joint name="finger_left_middle_joint" class="proximal" axis="0 0 -1"/>
          <geom name="finger_left_middle" class="middle_link"/>
          <body name="finger_left_front_link" pos="0 -0.055 0">
            <joint name="finger_left_front_joint" class="distal" axis="0 0 -1"/>
            <geom name="finger_left_front" class="pad" size="0.0115 0.0315 0.015" pos="-0.006 -0.0208 0" mass="0.00747"/>
            <!-- pad centre of the distal half of the flat pad; z axis = pad normal (out of the pad) -->
            <site name="left_tip" pos="-0.0175 -0.038 0" zaxis="-1 0 0"/>
          </body>
        </body>
      </body>

      <!-- right rotating finger: URDF finger_right_* -->
      <body name="finger_right_back_link" pos="0.0658 -0.0485 -0.04" euler="1.57079632679489 0 1.5707963267949">
        <joint name="finger_right_back_joint" class="rotation" axis="0 0 1"/>
        <geom name="finger_right_back" class="back_link"/>
        <body name="finger_right_middle_link" pos="0 0 0.06025" euler="-1.5707963267949 0 3.14159265358979">
          <joint name="finger_right_middle_joint" class="proximal" axis="0 0 -1"/>
          <geom name="finger_right_middle" class="middle_link"/>
          <body name="finger_right_front_link" pos="0 -0.055 0">
            <joint name="finger_right_front_joint" class="distal" axis="0 0 -1"/>
            <geom name="finger_right_front" class="pad" size="0.0115 0.0315 0.015" pos="-0.006 -0.0208 0" mass="0.00747"/>
            <site name="right_tip" pos="-0.0175 -0.038 0" zaxis="-1 0 0"/>
          </body>
        </body>
      </body>

      <!-- opposing finger: URDF finger_middle_* (its back joint is fixed in the URDF) -->
      <body name="finger_middle_back_link" pos="0.0658 0.0485 0" euler="-1.57079632679489 0 -1.5707963267949">
        <geom name="finger_middle_back" class="back_link"/>
        <body name="finger_middle_middle_link" pos="0 0 0.06025" euler="1.5707963267949 0 3.14159265358979">
          <joint name="finger_middle_middle_joint" class="proximal" axis="0 0 1"/>
          <geom name="finger_middle_middle" class="middle_link" pos="0 0.0275 0"/>
          <body name="finger_middle_front_link" pos="0 0.055 0" euler="0 0 -3.14159265358979">
            <joint name="finger_middle_front_joint" class="distal" axis="0 0 1"/>
            <geom name="finger_middle_front" class="pad" size="0.0115 0.0315 0.015" pos="0.006 -0.0208 0" mass="0.00747"/>
            <site name="middle_tip" pos="0.0175 -0.038 0" zaxis="1 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="finger_left_back" joint="finger_left_back_joint" class="rotation"/>
    <position name="finger_left_middle" joint="finger_left_middle_joint" class="proximal"/>
    <position name="finger_left_front" joint="finger_left_front_joint" class="distal"/>
    <position name="finger_right_back" joint="finger_right_back_joint" class="rotation"/>
    <position name="finger_right_middle" joint="finger_right_middle_joint" class="proximal"/>
    <position name="finger_right_front" joint="finger_right_front_joint" class="distal"/>
    <position name="finger_middle_middle" joint="finger_middle_middle_joint" class="proximal"/>
    <position name="finger_middle_front" joint="finger_middle_front_joint" class="distal"/>
  </actuator>
</mujoco>

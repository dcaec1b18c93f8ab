<!--
Allegro Hand V3, right, 4 fingers, 16 DoF, written for gpis-grasp with primitive geoms.

Kinematics: body offsets, body rotations, joint axes and joint ranges are the numbers of the MuJoCo
Menagerie model (wonik_allegro/right_hand.xml, BSD-2-Clause, itself from Wonik's URDF). Only the
root is re-expressed: the palm body sits at the origin with identity orientation (Menagerie turns it
with quat "0 1 0 1"), so the finger kinematics relative to the palm are unchanged. The tip geoms
and sites live in the distal bodies (Menagerie's *_tip bodies are rigidly fixed to them at zero
offset).

Frames: palm frame = Menagerie palm body frame. Fingers stand along +z, the index finger at +y,
the thumb comes out at +y below the fingers; flexion curls the fingers toward +x, so the palm
faces +x (the approach axis).

Geoms: Menagerie's collision boxes and tip capsules (sizes of the real links). Masses are the link
masses of Wonik's URDF (palm 0.4154 kg; finger base 0.0119, proximal 0.065, medial 0.0355,
distal 0.0096 + tip 0.0168; thumb base 0.0176, proximal 0.0119, medial 0.038, distal 0.0388 +
tip 0.0168); inertias follow from the geoms.

Fingertip sites: on the tip capsule's pad side (+x of the distal body, the side that faces the
palm when the finger flexes), where the cylinder meets the hemispherical end; the site z axis is
the pad normal (out of the pad).

Contacts: every link geom has contype=2 conaffinity=1, so links collide with objects of MuJoCo's
default contype=conaffinity=1 but not with each other. Actuators: a position servo per joint
(kp = 3 N m/rad, force limit 0.7 N m, about the Allegro's rated joint torque), ctrlrange = joint
range; joint damping 0.1 N m s/rad and armature 1e-3 kg m^2 keep them well damped at 2 ms.
-->
<mujoco model="allegro_right">
  <compiler angle="radian" autolimits="true"/>
  <visual>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
  </visual>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <default>
    <default class="allegro">
      <joint type="hinge" axis="0 1 0" limited="true" damping="0.1" armature="0.001"/>
      <geom type="box" contype="2" conaffinity="1" condim="4" friction="1 0.01 0.001" rgba="0.35 0.35 0.38 1"/>
      <site type="sphere" size="0.003" rgba="1 0.2 0.2 1"/>
      <position kp="3.0" forcerange="-0.7 0.7"/>
      <default class="base">
        <joint axis="0 0 1" range="-0.47 0.47"/>
        <position ctrlrange="-0.47 0.47"/>
        <geom size="0.0098 0.01375 0.0082" pos="0 0 0.0082" mass="0.0119"/>
      </default>
      <default class="proximal">
        <joint range="-0.196 1.61"/>
        <position ctrlrange="-0.196 1.61"/>
        <geom size="0.0098 0.01375 0.027" pos="0 0 0.027" mass="0.065"/>
      </default>
      <default class="medial">
        <joint range="-0.174 1.709"/>
        <position ctrlrange="-0.174 1.709"/>
        <geom size="0.0098 0.01375 0.0192" pos="0 0 0.0192" mass="0.0355"/>
      </default>
      <default class="distal">
        <joint range="-0.227 1.618"/>
        <position ctrlrange="-0.227 1.618"/>
        <geom size="0.0098 0.01375 0.008" pos="0 0 0.008" mass="0.0096"/>
      </default>
      <default class="fingertip">
        <geom type="capsule" size="0.012 0.01" pos="0 0 0.019" mass="0.0168" rgba="0.9 0.9 0.9 1"/>
      </default>
      <default class="thumb_base">
        <joint axis="-1 0 0" range="0.263 1.396"/>
        <position ctrlrange="0.263 1.396"/>
        <geom size="0.0179 0.017 0.02275" pos="-0.0179 0.009 0.0145" mass="0.0176"/>
      </default>
      <default class="thumb_proximal">
        <joint axis="0 0 1" range="-0.105 1.163"/>
        <position ctrlrange="-0.105 1.163"/>
        <geom size="0.0098 0.01375 0.00885" pos="0 0 0.00885" mass="0.0119"/>
      </default>
      <default class="thumb_medial">
        <joint range="-0.189 1.644"/>
        <position ctrlrange="-0.189 1.644"/>
        <geom size="0.0098 0.01375 0.0257" pos="0 0 0.0257" mass="0.038"/>
      </default>
      <default class="thumb_distal">
        <joint range="-0.162 1.719"/>
        <position ctrlrange="-0.162 1.719"/>
        <geom size="0.0098 0.01375 0.0157" pos="0 0 0.0157" mass="0.0388"/>
      </default>
      <default class="thumbtip">
        <geom type="capsule" size="0.012 0.008" pos="0 0 0.035" mass="0.0168" rgba="0.9 0.9 0.9 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="palm" childclass="allegro">
      <geom name="palm" size="0.0204 0.0565 0.0475" pos="-0.0093 0 -0.0475" mass="0.4154"/>

      <body name="ff_base" pos="0 0.0435 -0.001542" quat="0.999048 -0.0436194 0 0">
        <joint name="ffj0" class="base"/>
        <geom name="ff_base" class="base"/>
        <body name="ff_proximal" pos="0 0 0.0164">
          <joint name="ffj1" class="proximal"/>
          <geom name="ff_proximal" class="proximal"/>
          <body name="ff_medial" pos="0 0 0.054">
            <joint name="ffj2" class="medial"/>
            <geom name="ff_medial" class="medial"/>
            <body name="ff_distal" pos="0 0 0.0384">
              <joint name="ffj3" class="distal"/>
              <geom name="ff_distal" class="distal"/>
              <geom name="ff_tip" class="fingertip"/>
              <site name="ff_tip" pos="0.012 0 0.029" zaxis="1 0 0"/>
            </body>
          </body>
        </body>
      </body>

      <body name="mf_base" pos="0 0 0.0007">
        <joint name="mfj0" class="base"/>
        <geom name="mf_base" class="base"/>
        <body name="mf_proximal" pos="0 0 0.0164">
          <joint name="mfj1" class="proximal"/>
          <geom name="mf_proximal" class="proximal"/>
          <body name="mf_medial" pos="0 0 0.054">
            <joint name="mfj2" class="medial"/>
            <geom name="mf_medial" class="medial"/>
            <body name="mf_distal" pos="0 0 0.0384">
              <joint name="mfj3" class="distal"/>
              <geom name="mf_distal" class="distal"/>
              <geom name="mf_tip" class="fingertip"/>
              <site name="mf_tip" pos="0.012 0 0.029" zaxis="1 0 0"/>
            </body>
          </body>
        </body>
      </body>

      <body name="rf_base" pos="0 -0.0435 -0.001542" quat="0.999048 0.0436194 0 0">
        <joint name="rfj0" class="base"/>
        <geom name="rf_base" class="base"/>
        <body name="rf_proximal" pos="0 0 0.0164">
          <joint name="rfj1" class="proximal"/>
          <geom name="rf_proximal" class="proximal"/>
          <body name="rf_medial" pos="0 0 0.054">
            <joint name="rfj2" class="medial"/>
            <geom name="rf_medial" class="medial"/>
            <body name="rf_distal" pos="0 0 0.0384">
              <joint name="rfj3" class="distal"/>
              <geom name="rf_distal" class="distal"/>
              <geom name="rf_tip" class="fingertip"/>
              <site name="rf_tip" pos="0.012 0 0.029" zaxis="1 0 0"/>
            </body>
          </body>
        </body>
      </body>

      <body name="th_base" pos="-0.0182 0.019333 -0.045987" quat="0.477714 -0.521334 -0.521334 -0.477714">
        <joint name="thj0" class="thumb_base"/>
        <geom name="th_base" class="thumb_base"/>
        <body name="th_proximal" pos="-0.027 0.005 0.0399">
          <joint name="thj1" class="thumb_proximal"/>
          <geom name="th_proximal" class="thumb_proximal"/>
          <body name="th_medial" pos="0 0 0.0177">
            <joint name="thj2" class="thumb_medial"/>
            <geom name="th_medial" class="thumb_medial"/>
            <body name="th_distal" pos="0 0 0.0514">
              <joint name="thj3" class="thumb_distal"/>
              <geom name="th_distal" class="thumb_distal"/>
              <geom name="th_tip" class="thumbtip"/>
              <site name="th_tip" pos="0.012 0 0.043" zaxis="1 0 0"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="ffa0" joint="ffj0" class="base"/>
    <position name="ffa1" joint="ffj1" class="proximal"/>
    <position name="ffa2" joint="ffj2" class="medial"/>
    <position name="ffa3" joint="ffj3" class="distal"/>
    <position name="mfa0" joint="mfj0" class="base"/>
    <position name="mfa1" joint="mfj1" class="proximal"/>
    <position name="mfa2" joint="mfj2" class="medial"/>
    <position name="mfa3" joint="mfj3" class="distal"/>
    <position name="rfa0" joint="rfj0" class="base"/>
    <position name="rfa1" joint="rfj1" class="proximal"/>
    <position name="rfa2" joint="rfj2" class="medial"/>
    <position name="rfa3" joint="rfj3" class="distal"/>
    <position name="tha0" joint="thj0" class="thumb_base"/>
    <position name="tha1" joint="thj1" class="thumb_proximal"/>
    <position name="tha2" joint="thj2" class="thumb_medial"/>
    <position name="tha3" joint="thj3" class="thumb_distal"/>
  </actuator>
</mujoco>

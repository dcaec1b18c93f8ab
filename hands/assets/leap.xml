<!--
LEAP Hand, right, 4 fingers, 16 DoF, written for gpis-grasp with primitive geoms.

Kinematics: body offsets, body rotations, joint axes and joint ranges are the numbers of the MuJoCo
Menagerie model (leap_hand/right_hand.xml, MIT, from the dexsuite dex-urdf LEAP URDF). Only the root
is re-expressed: the palm body sits at the origin with identity orientation (Menagerie places it at
z = 0.1 turned by quat "0 1 0 0"), so the finger kinematics relative to the palm are unchanged.

Frames: palm frame = Menagerie palm body frame. Fingers stand along +x (index at y = +0.023,
middle at -0.022, ring at -0.068), the thumb sits at x = -0.069 and points along +y; flexion curls
the fingers toward -z, so the palm faces -z (the approach axis). Finger joints per finger: mcp
(flexion), rot (abduction), pip, dip; thumb: cmc, axl, mcp, ipl (Menagerie's names and order).

Geoms: boxes merged from the URDF/Menagerie collision boxes (one or two per link, each covering the
link's boxes in that region), plus a capsule for each soft fingertip, which ends at the URDF's
*_tip_head point (0, -0.048, 0.015) in a finger distal frame, (0, -0.06, -0.015) in the thumb's.
Masses are the URDF link masses (palm 0.237, base 0.044, proximal 0.032, middle 0.037, distal
0.016; thumb 0.032, 0.003, 0.038, 0.049 kg); inertias follow from the geoms.

Fingertip sites: on the pad side of the tip capsule (-x of the distal body, the side toward which
the finger flexes), 12 mm from its end; the site z axis is the pad normal (out of the pad).

Contacts: every link geom has contype=2 conaffinity=1, so links collide with objects of MuJoCo's
default contype=conaffinity=1 but not with each other. Actuators: a position servo per joint
(kp = 3 N m/rad as in Menagerie, force limit 0.95 N m = the URDF effort), ctrlrange = joint range;
joint damping 0.1 N m s/rad and armature 1e-3 kg m^2 keep them well damped at 2 ms.
-->
<mujoco model="leap_right">
  <compiler angle="radian" autolimits="true"/>
  <visual>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
  </visual>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <default>
    <default class="leap">
      <joint type="hinge" axis="0 0 -1" limited="true" damping="0.1" armature="0.001"/>
      <geom type="box" contype="2" conaffinity="1" condim="4" friction="1 0.01 0.001" rgba="0.35 0.35 0.38 1"/>
      <site type="sphere" size="0.003" rgba="1 0.2 0.2 1"/>
      <position kp="3.0" forcerange="-0.95 0.95"/>
      <default class="mcp">
        <joint range="-0.314 2.23"/>
        <position ctrlrange="-0.314 2.23"/>
      </default>
      <default class="rot">
        <joint range="-1.047 1.047"/>
        <position ctrlrange="-1.047 1.047"/>
      </default>
      <default class="pip">
        <joint range="-0.506 1.885"/>
        <position ctrlrange="-0.506 1.885"/>
      </default>
      <default class="dip">
        <joint range="-0.366 2.042"/>
        <position ctrlrange="-0.366 2.042"/>
      </default>
      <default class="thumb_cmc">
        <joint range="-0.349 2.094"/>
        <position ctrlrange="-0.349 2.094"/>
      </default>
      <default class="thumb_axl">
        <joint range="-0.349 2.094"/>
        <position ctrlrange="-0.349 2.094"/>
      </default>
      <default class="thumb_mcp">
        <joint range="-0.47 2.443"/>
        <position ctrlrange="-0.47 2.443"/>
      </default>
      <default class="thumb_ipl">
        <joint range="-1.34 1.88"/>
        <position ctrlrange="-1.34 1.88"/>
      </default>
      <!-- finger links (body frames of Menagerie's *_bs, *_px, *_md, *_ds) -->
      <default class="base_bracket">
        <geom size="0.01 0.011 0.017" pos="0 0.01 0.015" mass="0.014"/>
      </default>
      <default class="base_motor">
        <geom size="0.016 0.022 0.014" pos="-0.027 0.04 0.017" mass="0.030"/>
      </default>
      <default class="proximal">
        <geom size="0.017 0.013 0.011" pos="0.0075 -0.0002 -0.011" mass="0.032"/>
      </default>
      <default class="middle_bracket">
        <geom size="0.01 0.0135 0.017" pos="0 -0.008 0.015" mass="0.012"/>
      </default>
      <default class="middle_motor">
        <geom size="0.017 0.011 0.013" pos="0.0075 -0.035 0.015" mass="0.025"/>
      </default>
      <default class="distal_bracket">
        <geom size="0.01 0.0125 0.017" pos="0 -0.0075 0.015" mass="0.008"/>
      </default>
      <default class="fingertip">
        <geom type="capsule" size="0.011" fromto="0 -0.025 0.015 0 -0.037 0.015" mass="0.008" rgba="0.95 0.95 0.95 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="palm" childclass="leap">
      <geom name="palm" size="0.051 0.0605 0.02305" pos="-0.049 -0.0355 -0.01155" mass="0.237"/>

      <body name="if_bs" pos="-0.007 0.023 -0.0187" quat="0.500003 0.5 0.5 -0.499997">
        <joint name="if_mcp" class="mcp"/>
        <geom name="if_bs_bracket" class="base_bracket"/>
        <geom name="if_bs_motor" class="base_motor"/>
        <body name="if_px" pos="-0.0122 0.0381 0.0145" quat="0.500003 -0.5 -0.499997 0.5">
          <joint name="if_rot" class="rot"/>
          <geom name="if_px" class="proximal"/>
          <body name="if_md" pos="0.015 0.0143 -0.013" quat="0.500003 0.5 -0.5 0.499997">
            <joint name="if_pip" class="pip"/>
            <geom name="if_md_bracket" class="middle_bracket"/>
            <geom name="if_md_motor" class="middle_motor"/>
            <body name="if_ds" pos="0 -0.0361 0.0002">
              <joint name="if_dip" class="dip"/>
              <geom name="if_ds_bracket" class="distal_bracket"/>
              <geom name="if_tip" class="fingertip"/>
              <site name="if_tip" pos="-0.011 -0.036 0.015" zaxis="-1 0 0"/>
            </body>
          </body>
        </body>
      </body>

      <body name="mf_bs" pos="-0.0071 -0.0224 -0.0187" quat="0.500003 0.5 0.5 -0.499997">
        <joint name="mf_mcp" class="mcp"/>
        <geom name="mf_bs_bracket" class="base_bracket"/>
        <geom name="mf_bs_motor" class="base_motor"/>
        <body name="mf_px" pos="-0.0122 0.0381 0.0145" quat="0.500003 -0.5 -0.499997 0.5">
          <joint name="mf_rot" class="rot"/>
          <geom name="mf_px" class="proximal"/>
          <body name="mf_md" pos="0.015 0.0143 -0.013" quat="0.500003 0.5 -0.5 0.499997">
            <joint name="mf_pip" class="pip"/>
            <geom name="mf_md_bracket" class="middle_bracket"/>
            <geom name="mf_md_motor" class="middle_motor"/>
            <body name="mf_ds" pos="0 -0.0361 0.0002">
              <joint name="mf_dip" class="dip"/>
              <geom name="mf_ds_bracket" class="distal_bracket"/>
              <geom name="mf_tip" class="fingertip"/>
              <site name="mf_tip" pos="-0.011 -0.036 0.015" zaxis="-1 0 0"/>
            </body>
          </body>
        </body>
      </body>

      <body name="rf_bs" pos="-0.00709 -0.0678 -0.0187" quat="0.500003 0.5 0.5 -0.499997">
        <joint name="rf_mcp" class="mcp"/>
        <geom name="rf_bs_bracket" class="base_bracket"/>
        <geom name="rf_bs_motor" class="base_motor"/>
        <body name="rf_px" pos="-0.0122 0.0381 0.0145" quat="0.500003 -0.5 -0.499997 0.5">
          <joint name="rf_rot" class="rot"/>
          <geom name="rf_px" class="proximal"/>
          <body name="rf_md" pos="0.015 0.0143 -0.013" quat="0.500003 0.5 -0.5 0.499997">
            <joint name="rf_pip" class="pip"/>
            <geom name="rf_md_bracket" class="middle_bracket"/>
            <geom name="rf_md_motor" class="middle_motor"/>
            <body name="rf_ds" pos="0 -0.03609 0.0002">
              <joint name="rf_dip" class="dip"/>
              <geom name="rf_ds_bracket" class="distal_bracket"/>
              <geom name="rf_tip" class="fingertip"/>
              <site name="rf_tip" pos="-0.011 -0.036 0.015" zaxis="-1 0 0"/>
            </body>
          </body>
        </body>
      </body>

      <body name="th_mp" pos="-0.0693 -0.0012 -0.0216" quat="0.707109 0 0.707105 0">
        <joint name="th_cmc" class="thumb_cmc"/>
        <geom name="th_mp" size="0.017 0.013 0.011" pos="-0.0075 -0.0002 -0.011" mass="0.032"/>
        <body name="th_bs" pos="0 0.0143 -0.013" quat="0.500003 0.5 -0.5 0.499997">
          <joint name="th_axl" class="thumb_axl"/>
          <geom name="th_bs" size="0.009 0.017 0.0115" pos="0 0 -0.0115" mass="0.003"/>
          <body name="th_px" pos="0 0.0145 -0.017" quat="0.707109 -0.707105 0 0">
            <joint name="th_mcp" class="thumb_mcp"/>
            <geom name="th_px_body" size="0.01425 0.02125 0.017" pos="-0.00425 0.01175 -0.014" mass="0.030"/>
            <geom name="th_px_bracket" size="0.007 0.01 0.017" pos="0 0.042 -0.014" mass="0.008"/>
            <body name="th_ds" pos="0 0.0466 0.0002" quat="1.32679e-06 0 0 1">
              <joint name="th_ipl" class="thumb_ipl"/>
              <geom name="th_ds_body" size="0.0145 0.0205 0.014" pos="0.0045 -0.011 -0.015" mass="0.039"/>
              <geom name="th_tip" class="fingertip" fromto="0 -0.037 -0.015 0 -0.049 -0.015" mass="0.010"/>
              <site name="th_tip" pos="-0.011 -0.047 -0.015" zaxis="-1 0 0"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="if_mcp" joint="if_mcp" class="mcp"/>
    <position name="if_rot" joint="if_rot" class="rot"/>
    <position name="if_pip" joint="if_pip" class="pip"/>
    <position name="if_dip" joint="if_dip" class="dip"/>
    <position name="mf_mcp" joint="mf_mcp" class="mcp"/>
    <position name="mf_rot" joint="mf_rot" class="rot"/>
    <position name="mf_pip" joint="mf_pip" class="pip"/>
    <position name="mf_dip" joint="mf_dip" class="dip"/>
    <position name="rf_mcp" joint="rf_mcp" class="mcp"/>
    <position name="rf_rot" joint="rf_rot" class="rot"/>
    <position name="rf_pip" joint="rf_pip" class="pip"/>
    <position name="rf_dip" joint="rf_dip" class="dip"/>
    <position name="th_cmc" joint="th_cmc" class="thumb_cmc"/>
    <position name="th_axl" joint="th_axl" class="thumb_axl"/>
    <position name="th_mcp" joint="th_mcp" class="thumb_mcp"/>
    <position name="th_ipl" joint="th_ipl" class="thumb_ipl"/>
  </actuator>
</mujoco>

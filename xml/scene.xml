<!-- The mobile arm in front of the door. Physics options are chosen for MJX: a 4 ms step with
the implicit-fast integrator, Newton's solver with few iterations, and only the contact pairs
listed below (every geom has contype = conaffinity = 0), since MJX pays for each pair. -->
<mujoco model="door_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.004" integrator="implicitfast" solver="Newton" iterations="4" ls_iterations="8" cone="pyramidal"/>
  <include file="arm.xml"/>
  <include file="door.xml"/>
  <visual>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/>
    <global offwidth="640" offheight="480"/>
  </visual>
  <worldbody>
    <light name="ceiling" pos="0.5 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="4 4 0.1" contype="0" conaffinity="0" rgba="0.55 0.55 0.5 1"/>
  </worldbody>
  <contact>
    <!-- grasp: fingers and palm on the lever -->
    <pair name="grasp_left" geom1="finger_left_pad" geom2="handle_lever" condim="3" friction="1.5 1.5 0.005 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001 0.5 2"/>
    <pair name="grasp_right" geom1="finger_right_pad" geom2="handle_lever" condim="3" friction="1.5 1.5 0.005 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001 0.5 2"/>
    <pair name="palm_handle" geom1="gripper_palm" geom2="handle_lever" condim="3"/>
    <!-- gripper and arm against the panel (the collision penalty reads these) -->
    <pair name="palm_panel" geom1="gripper_palm" geom2="door_panel_geom" condim="3"/>
    <pair name="wrist_panel" geom1="link5_geom" geom2="door_panel_geom" condim="3"/>
    <pair name="forearm_panel" geom1="link4_geom" geom2="door_panel_geom" condim="3"/>
    <pair name="base_panel" geom1="base_chassis" geom2="door_panel_geom" condim="3"/>
  </contact>
</mujoco>

<!-- A lever-handle door in its frame, in the scene's default placement.

Door frame ("door_root", a mocap body so a simulator can place it per episode): origin on the
floor at the hinge axis N; +x is the door's outward normal (the side the robot stands on and the
side the door opens to: a pull door), +y runs along the closed panel from the hinge to the latch
edge, +z is up. This is the hinge on the robot's left; door_rl.door mirrors y for the right.

Panel: 0.85 m x 2.0 m x 0.04 m, 15 kg, on "door_hinge" (about -z so positive angles open it
toward +x), range 0-100 deg, damped. Handle: a 0.13 m lever on "handle_hinge" (axis M = +x,
normal to the panel; positive angles turn the free end down), range 0-60 deg, with a spring
preloaded against its rest stop (springref -0.35 rad) so it returns to rest when released. The
latch (the panel is held closed until the handle is past 30 deg) is applied by door_rl.door. -->
<mujoco model="door">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="door">
      <geom contype="0" conaffinity="0" rgba="0.62 0.45 0.3 1"/>
    </default>
  </default>
  <worldbody>
    <body name="door_root" mocap="true" pos="0.75 0.6825 0" quat="0 0 0 1" childclass="door">
      <geom name="door_frame_hinge_post" type="box" size="0.06 0.04 1.05" pos="-0.06 -0.045 1.05" rgba="0.85 0.85 0.8 1"/>
      <geom name="door_frame_latch_post" type="box" size="0.06 0.04 1.05" pos="-0.06 0.895 1.05" rgba="0.85 0.85 0.8 1"/>
      <geom name="door_frame_header" type="box" size="0.06 0.51 0.05" pos="-0.06 0.425 2.05" rgba="0.85 0.85 0.8 1"/>
      <geom name="wall_hinge_side" type="box" size="0.06 0.6 1.3" pos="-0.06 -0.685 1.3" rgba="0.9 0.9 0.88 1"/>
      <geom name="wall_latch_side" type="box" size="0.06 0.6 1.3" pos="-0.06 1.535 1.3" rgba="0.9 0.9 0.88 1"/>
      <body name="door_panel">
        <joint name="door_hinge" type="hinge" axis="0 0 -1" range="0 1.7453293" damping="3" frictionloss="0.3" armature="0.05"/>
        <geom name="door_panel_geom" type="box" size="0.02 0.425 1.0" pos="-0.02 0.425 1.01" mass="15"/>
        <geom name="door_latch_bolt" type="box" size="0.008 0.01 0.012" pos="-0.02 0.86 1.0" mass="0" rgba="0.7 0.7 0.7 1"/>
        <site name="door_hinge_site" pos="0 0 1.0" size="0.01"/>
        <body name="handle" pos="0 0.78 1.0">
          <joint name="handle_hinge" type="hinge" axis="1 0 0" range="0 1.0471976" stiffness="1.5" springref="-0.35" damping="0.05"/>
          <geom name="handle_rose" type="cylinder" size="0.03 0.005" pos="0.005 0 0" zaxis="1 0 0" mass="0.05" rgba="0.7 0.7 0.72 1"/>
          <geom name="handle_shaft" type="capsule" fromto="0 0 0 0.06 0 0" size="0.009" mass="0.05" rgba="0.7 0.7 0.72 1"/>
          <geom name="handle_lever" type="capsule" fromto="0.06 0 0 0.06 -0.13 0" size="0.011" mass="0.2" rgba="0.7 0.7 0.72 1"/>
          <site name="handle_pivot" pos="0.06 0 0" size="0.006"/>
          <site name="handle_grasp" pos="0.06 -0.0975 0" size="0.006" rgba="0.2 1 0.2 1"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>

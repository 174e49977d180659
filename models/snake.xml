<!--
  The wheeled three-link snake of Yona & Or (Sections 2-4, Fig. 1): a middle link of length 2h with
  two side links of length 2l on actuated vertical-axis joints, each link riding on one wheel at its
  centre. The wheels roll freely along their link and resist lateral slip by Coulomb friction
  (|lambda_i| <= mu_i N_i, Eq. 18-19).

  The numbers below are the paper's robot (h = l = 0.1 m, 0.17 kg uniform rods, mu = 0.2, Section 5).
  snake_mj/model.py edits this file through mujoco.MjSpec to apply any other RobotParams; it changes
  values only, never the structure. See models/README.md for the model card.

  Coordinates (Section 2): q = (x, y, theta, phi1, phi2). The joints are named after the paper's
  symbols and oriented so that each joint's qpos IS the paper's coordinate, with the same sign:
    x, y   : slides of the middle link's centre r0 (world axes)
    theta  : hinge about +z, heading of the middle link (counter-clockwise positive)
    phi1   : hinge about -z, so link 1 heads at theta - phi1 (Eq. 1)
    phi2   : hinge about +z, so link 2 heads at theta + phi2 (Eq. 1)
  Three further kinds of joint are not in the paper's q; they exist so that MuJoCo reproduces its
  assumptions exactly:
    z0, z1, z2       : a vertical slide per link, so each link's weight goes to its own wheel only
                       and N_i = m_i g whatever the shape (Section 4's assumption); with a rigid
                       chain the three normal forces would depend on the shape.
    spin0..spin2     : the wheels' axles (hinges about the link's lateral axis): free rolling
                       along the link with no longitudinal friction.
-->
<mujoco model="three_link_snake">
  <compiler angle="radian" autolimits="true"/>

  <!-- discrete: the constraint solve and the implicit update share one effective inertia
         M + h D + h^2 K, which includes the servos' kp and kv. With implicitfast the noslip pass
         works in M alone and the servo damping leaves a creep that grows with kv (measured:
         2.5e-5 m/s at kv = 3, 6e-4 m/s at kv = 120), and stiff servos would be unstable.
       elliptic cone: the friction force is bounded by the true Coulomb disc |f_t| <= mu f_n.
       impratio = 1e-6: the main solver's friction rows are made ~10^6 times softer than the
         normal rows, so the main solve is in effect frictionless and cannot inflate the normal
         force of a sliding wheel (at impratio = 1 a sliding wheel's N_i swings 0-7 m_i g; at 1e-4
         a fast-sliding wheel of the circle gait still reached 1.2 m_i g at omega = 9 and lifted
         off its 3 micron rest penetration; at 1e-6 N_i = m_i g to 4e-12).
       noslip: then re-solves the friction alone, with R = 0 and the normal forces held fixed: a
         time-stepping Coulomb law (stick if |f_t| < mu N is enough, else slide on the cone).
       The timestep here is nominal: snake_mj/sim.py sets dt = T / n so a gait period T is an
       integer number n of steps. -->
  <option timestep="2e-4" integrator="discrete" cone="elliptic" impratio="1e-6"
          iterations="100" tolerance="1e-10" noslip_iterations="50" noslip_tolerance="1e-12"
          gravity="0 0 -9.81"/>

  <size memory="1M"/>

  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <default>
    <default class="snake">
      <!-- No joint friction, damping, armature or limits: the paper's joints are ideal. -->
      <joint damping="0" armature="0" frictionloss="0"/>
      <!-- Only the wheels touch the floor, and only through the explicit <pair>s below. -->
      <geom contype="0" conaffinity="0" group="1"/>

      <!-- Vertical slide: carries no vertical force, so N_i = m_i g (Section 4). -->
      <default class="lift">
        <joint type="slide" axis="0 0 1"/>
      </default>
      <!-- Planar revolute joint (theta, phi1, phi2). -->
      <default class="yaw">
        <joint type="hinge" axis="0 0 1"/>
      </default>
      <!-- Link body: a visual rod, mass and inertia set by <inertial>. -->
      <default class="link">
        <geom type="capsule" size="0.006" rgba="0.25 0.45 0.75 1"/>
      </default>
      <!-- Wheel: a sphere of radius 0.01 m on an axle along the link's lateral (local y) axis. -->
      <default class="wheel">
        <joint type="hinge" axis="0 1 0"/>
        <geom type="sphere" size="0.01" rgba="0.15 0.15 0.15 1" group="2"/>
      </default>
      <!-- Servo: position feedback kp [N m/rad] on the gait angle phi_i(t) ... -->
      <default class="servo">
        <position kp="40000"/>
      </default>
      <!-- ... plus velocity feedback kv [N m s/rad] on the gait rate phidot_i(t) (a feed-forward
           of the desired velocity, not plain damping). On the side link's joint inertia
           4 m l^2/3 = 2.3e-3 kg m^2 this is a stiff, overdamped tracker (4200 rad/s, zeta ~ 6):
           the paper prescribes the shape exactly, and Delta d converges as kp grows
           (+0.9% at kp = 1e3, +0.1% at 1e4, +0.01% at 4e4 against the hybrid model, omega = 3.6). -->
      <default class="rate">
        <velocity kv="120"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 2" dir="0 0 -1" directional="true"/>
    <!-- The ground, z = 0. Its own friction is not used: each wheel's contact is a <pair>. -->
    <geom name="floor" type="plane" size="0 0 0.05" rgba="0.8 0.8 0.8 1" contype="0" conaffinity="0"/>

    <!-- Link 0, the middle link: body frame at its centre r0 = (x, y), x-axis along e0. The body
         sits one wheel radius above the floor so the wheels just touch at qpos = 0. -->
    <body name="link0" childclass="snake" pos="0 0 0.01">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z0" class="lift"/>
      <joint name="theta" class="yaw"/>
      <!-- Uniform rod of length 2h: m0 minus the wheel's mass; Izz = m0 h^2/3 minus the wheel's. -->
      <inertial pos="0 0 0" mass="0.16999" diaginertia="1e-6 0.00056663 0.00056663"/>
      <geom name="rod0" class="link" fromto="-0.1 0 0 0.1 0 0"/>
      <site name="r0" pos="0 0 0" size="0.004"/>

      <!-- Wheel 0 at r0. -->
      <body name="wheel0">
        <joint name="spin0" class="wheel"/>
        <inertial pos="0 0 0" mass="0.00001" diaginertia="4e-10 4e-10 4e-10"/>
        <geom name="wheel0" class="wheel"/>
      </body>

      <!-- Link 1, the front link: frame at the joint r0 + h e0, x-axis along e1 (heading theta - phi1). -->
      <body name="link1" pos="0.1 0 0">
        <joint name="phi1" class="yaw" axis="0 0 -1"/>
        <joint name="z1" class="lift"/>
        <inertial pos="0.1 0 0" mass="0.16999" diaginertia="1e-6 0.00056663 0.00056663"/>
        <geom name="rod1" class="link" fromto="0 0 0 0.2 0 0"/>
        <!-- Wheel 1 at r1 = r0 + h e0 + l e1. -->
        <body name="wheel1" pos="0.1 0 0">
          <joint name="spin1" class="wheel"/>
          <inertial pos="0 0 0" mass="0.00001" diaginertia="4e-10 4e-10 4e-10"/>
          <geom name="wheel1" class="wheel"/>
        </body>
      </body>

      <!-- Link 2, the rear link: frame at the joint r0 - h e0, x-axis along e2 (heading theta + phi2),
           so the link extends along its -x axis. -->
      <body name="link2" pos="-0.1 0 0">
        <joint name="phi2" class="yaw"/>
        <joint name="z2" class="lift"/>
        <inertial pos="-0.1 0 0" mass="0.16999" diaginertia="1e-6 0.00056663 0.00056663"/>
        <geom name="rod2" class="link" fromto="0 0 0 -0.2 0 0"/>
        <!-- Wheel 2 at r2 = r0 - h e0 - l e2. -->
        <body name="wheel2" pos="-0.1 0 0">
          <joint name="spin2" class="wheel"/>
          <inertial pos="0 0 0" mass="0.00001" diaginertia="4e-10 4e-10 4e-10"/>
          <geom name="wheel2" class="wheel"/>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- One contact per wheel with its own Coulomb coefficient mu_i (isotropic: the wheel's axle makes
       rolling free, so the only friction that acts is the lateral one). condim 3 = normal + two
       tangential directions, no torsional or rolling friction.
       solref: the normal rows, critically damped, timeconst 2 ms = 10 steps.
       solreffriction: timeconst 2 dt / dmax (dmax = 0.95, the default solimp): the noslip pass
       then aims at zero slip velocity at the end of the step (deadbeat), not a decay. -->
  <contact>
    <pair name="wheel0" geom1="floor" geom2="wheel0" condim="3" friction="0.2 0.2 0 0 0"
          solref="0.002 1" solreffriction="0.00042 1"/>
    <pair name="wheel1" geom1="floor" geom2="wheel1" condim="3" friction="0.2 0.2 0 0 0"
          solref="0.002 1" solreffriction="0.00042 1"/>
    <pair name="wheel2" geom1="floor" geom2="wheel2" condim="3" friction="0.2 0.2 0 0 0"
          solref="0.002 1" solreffriction="0.00042 1"/>
  </contact>

  <!-- Each joint's servo pair: ctrl of the position actuator = phi_i(t), of the velocity actuator =
       phidot_i(t) (Eq. 9). Their summed force is the joint torque tau_i of Eq. 13. -->
  <actuator>
    <position name="phi1_servo" class="servo" joint="phi1"/>
    <position name="phi2_servo" class="servo" joint="phi2"/>
    <velocity name="phi1_rate" class="rate" joint="phi1"/>
    <velocity name="phi2_rate" class="rate" joint="phi2"/>
  </actuator>

  <sensor>
    <!-- The ground's force on each wheel, world frame (netforce reduction): z is N_i, the horizontal
         part projected on u_i is lambda_i. "found" is 1 while the wheel touches the floor. -->
    <contact name="wheel0_force" geom1="floor" geom2="wheel0" data="found force" reduce="netforce"/>
    <contact name="wheel1_force" geom1="floor" geom2="wheel1" data="found force" reduce="netforce"/>
    <contact name="wheel2_force" geom1="floor" geom2="wheel2" data="found force" reduce="netforce"/>
    <!-- Joint torques tau_1, tau_2 (paper's sign: the joints' axes already follow it). -->
    <jointactuatorfrc name="tau1" joint="phi1"/>
    <jointactuatorfrc name="tau2" joint="phi2"/>
  </sensor>
</mujoco>

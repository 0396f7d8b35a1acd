<!--
  Tensegrity hopper (Kurenkov, Hamed, Savin): two rigid links held together by 8 actuated cables.

  Every number below is the original NTRT model's (hany606/tensegrity-vertical-stability,
  src/dev/jumper/JumperModel.cpp), converted from centimetres/y-up to SI/z-up: lengths / 100,
  stiffness and damping unchanged, forces / 100. The source of each value is noted beside it.
  This file is the one place these facts live; the Python code reads them from the compiled model.

  Nodes (sites), in the order the observation uses:
    n0..n3  frame corners at (+x+y), (-x+y), (-x-y), (+x-y), 0.05 m from the centre along x and y
    n4      leg bottom (the foot), n5 leg top
  Cables (tendons / actuators), in the order of the observation and the action:
    c0..c3  n4 -> n0..n3   (bottom cables)
    c4..c7  n5 -> n0..n3   (top cables)
-->
<mujoco model="tensegrity_hopper">
  <compiler angle="radian" autolimits="true"/>

  <!-- 1 ms step as in NTRT. Newton with few iterations: 12 dofs and at most 5 contacts converge in
       a handful, and every iteration is paid by every environment of an MJX batch. -->
  <option timestep="0.001" gravity="0 0 -9.81" solver="Newton" iterations="4" ls_iterations="6"
          cone="pyramidal" integrator="Euler">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <!-- Rods: radius 0.2 cm. They carry mass and inertia but never collide (contype=conaffinity=0):
         the rods of the two links never touch in the original, and only rod ends meet the ground. -->
    <default class="rod">
      <geom type="capsule" size="0.002" contype="0" conaffinity="0" rgba="0.8 0.45 0.1 1"/>
    </default>
    <!-- Node caps: the only geoms that collide, and only with the floor (contype 1 against the
         floor's conaffinity 1; nodes have conaffinity 0, so node-node pairs are never generated).
         Massless: the rods carry the masses. Ground friction 0.5 (NTRT ground box). A stiff contact
         (time constant 4 ms, 4 steps) limits, but does not prevent, sinking: at a 1 m touchdown the foot
         goes 19 mm and the frame corners 13 mm into the floor (measured; a converged solver agrees). -->
    <default class="node">
      <geom type="sphere" size="0.002" mass="0" contype="1" conaffinity="0" condim="3"
            friction="0.5" solref="0.004 1" rgba="0.2 0.2 0.2 1"/>
    </default>
    <!-- A cable: rest length l0 is the actuator's activation (integrator: d l0/dt = ctrl).
         Force along the tendon = gain*act + b0 + b1*length + b2*velocity
                                = k*(l0 - length) - c*velocity, with
         k = 3000 N/m (stiffness 3000) and c = 30 N s/m (damping 30).
         forcerange [-300, 0] makes it a cable: it only pulls (a slack cable, length < l0, gives 0 N and
         never pushes) and its tension is capped at 300 N (NTRT maxTension 30000).
         ctrlrange is the motor speed, 0.3 m/s (NTRT targetVelocity 30 cm/s): the rest length moves at
         most 0.3 mm per step. actrange bounds the rest length: lower 0.001 m (NTRT minRestLength 0.1 cm);
         upper 0.1225 m, the node-to-node length at the start pose (a cable that long is just slack
         there), so from the start every motor can let its cable out by 40 mm as well as pull it in.
         The authors' code capped it at the starting rest length 0.0824745 m: motors could only shorten.
         Measured with the LQR baseline (benchmarks/lqr_rest_length.py: 3 start-rate axes per start,
         "full" = 20 s standing, start rest lengths 0.0824745 m in every case): over stance starts at
         0.05 to 1.5 rad/s, 15/15 full with 0.1225 against 12/15 with 0.0824745 (and 12/15 with 0.1025);
         at 1.5 rad/s 3/3 against 0/3. Over 21 drops from 0.1 to 1 m at 0 to 0.2 rad/s, 11/21 against
         12/21: from 1 m at 0.05 rad/s 2/3 against 0/3, but from 0.3 m at 0.05 rad/s 0/3 against 3/3,
         where this LQR lets the top cables out to 0.102 m in the rebound and the frame tips (the authors'
         cap stops it there). A wider range only adds options, so it cannot lower the best achievable
         score, and it keeps a policy's actions from sitting on a limit at the start;
         EnvParams.rest_length_max restores the authors' range.
         Why this form: it is plain integrator dynamics, affine bias and
         clamped force/activation, all of which MJX implements exactly as MuJoCo C does. A tendon
         spring with a deadband would also be one-sided, but its rest length cannot be actuated.
         Difference from NTRT: NTRT clips the damping term to +-k*stretch while stretched and gives 0
         when slack; here the damping term is not clipped before the force clamp, so a slack cable
         that lengthens faster than k*(l0-length)/c pulls with the small excess (never pushes). -->
    <default class="cable">
      <general dyntype="integrator" gaintype="fixed" gainprm="3000" biastype="affine"
               biasprm="0 -3000 -30" ctrlrange="-0.3 0.3" forcerange="-300 0"
               actlimited="true" actrange="0.001 0.1225"/>
    </default>
    <site size="0.004" rgba="0.1 0.1 0.9 1"/>
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.85 0.85 0.85" rgb2="0.7 0.7 0.7"
             width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.05"/>
  </asset>

  <worldbody>
    <light pos="0 -1 3" dir="0 0.3 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="0" conaffinity="1"
          friction="0.5"/>

    <!-- Frame: a 0.10 m square of 4 rods fused into one body, mass 4 x 6.283 = 25.13 kg.
         Body origin = its centre of mass. Start pose is set by the "drop" keyframe. -->
    <body name="frame" pos="0 0 1.102">
      <freejoint name="frame"/>
      <geom class="rod" name="frame_px" fromto=" 0.05 -0.05 0  0.05  0.05 0" mass="6.283"/>
      <geom class="rod" name="frame_nx" fromto="-0.05 -0.05 0 -0.05  0.05 0" mass="6.283"/>
      <geom class="rod" name="frame_py" fromto="-0.05  0.05 0  0.05  0.05 0" mass="6.283"/>
      <geom class="rod" name="frame_ny" fromto="-0.05 -0.05 0  0.05 -0.05 0" mass="6.283"/>
      <site name="n0" pos=" 0.05  0.05 0"/>
      <site name="n1" pos="-0.05  0.05 0"/>
      <site name="n2" pos="-0.05 -0.05 0"/>
      <site name="n3" pos=" 0.05 -0.05 0"/>
      <geom class="node" name="n0" pos=" 0.05  0.05 0"/>
      <geom class="node" name="n1" pos="-0.05  0.05 0"/>
      <geom class="node" name="n2" pos="-0.05 -0.05 0"/>
      <geom class="node" name="n3" pos=" 0.05 -0.05 0"/>
    </body>

    <!-- Leg: one 0.20 m rod through the frame's centre, mass 12.57 kg. Body origin = its centre.
         Only the foot n4 has a contact geom: the top node n5 can reach the floor only with the leg
         tilted far past the 20 deg termination limit, so a pair for it would be pure cost. -->
    <body name="leg" pos="0 0 1.102">
      <freejoint name="leg"/>
      <geom class="rod" name="leg" fromto="0 0 -0.1 0 0 0.1" mass="12.57" rgba="0.1 0.45 0.8 1"/>
      <site name="n4" pos="0 0 -0.1"/>
      <site name="n5" pos="0 0  0.1"/>
      <geom class="node" name="n4" pos="0 0 -0.1"/>
    </body>
  </worldbody>

  <tendon>
    <!-- Node-to-node length at the start: sqrt(0.05^2 + 0.05^2 + 0.1^2) = 0.122474 m. -->
    <spatial name="c0" width="0.0015" rgba="0.9 0.1 0.1 1"><site site="n4"/><site site="n0"/></spatial>
    <spatial name="c1" width="0.0015" rgba="0.9 0.1 0.1 1"><site site="n4"/><site site="n1"/></spatial>
    <spatial name="c2" width="0.0015" rgba="0.9 0.1 0.1 1"><site site="n4"/><site site="n2"/></spatial>
    <spatial name="c3" width="0.0015" rgba="0.9 0.1 0.1 1"><site site="n4"/><site site="n3"/></spatial>
    <spatial name="c4" width="0.0015" rgba="0.1 0.6 0.1 1"><site site="n5"/><site site="n0"/></spatial>
    <spatial name="c5" width="0.0015" rgba="0.1 0.6 0.1 1"><site site="n5"/><site site="n1"/></spatial>
    <spatial name="c6" width="0.0015" rgba="0.1 0.6 0.1 1"><site site="n5"/><site site="n2"/></spatial>
    <spatial name="c7" width="0.0015" rgba="0.1 0.6 0.1 1"><site site="n5"/><site site="n3"/></spatial>
  </tendon>

  <actuator>
    <general class="cable" name="c0" tendon="c0"/>
    <general class="cable" name="c1" tendon="c1"/>
    <general class="cable" name="c2" tendon="c2"/>
    <general class="cable" name="c3" tendon="c3"/>
    <general class="cable" name="c4" tendon="c4"/>
    <general class="cable" name="c5" tendon="c5"/>
    <general class="cable" name="c6" tendon="c6"/>
    <general class="cable" name="c7" tendon="c7"/>
  </actuator>

  <keyframe>
    <!-- The drop: both links upright and concentric, centre 1.102 m up, so the foot cap's lowest
         point is 1.000 m above the floor (paper: "placed 1 m above the ground"; NTRT lifts the centre
         to 1 m, foot 0.9 m). Rest lengths 0.0824745 m = 0.122474 - 0.04: stretch 0.04 m gives the
         120 N pretension (NTRT pretension 12000). -->
    <key name="drop"
         qpos="0 0 1.102 1 0 0 0  0 0 1.102 1 0 0 0"
         act="0.0824745 0.0824745 0.0824745 0.0824745 0.0824745 0.0824745 0.0824745 0.0824745"/>
  </keyframe>
</mujoco>

# The spatial task (N = 6) on the iiwa 14 with a moving target and two
# moving spheres that cross the arm. Lengths in m, angles in rad; rotation
# vectors theta k (the paper's equivalent angle-axis about the base).
#
# Motions:
# - target: held for 2 s at (0.5, 0.1, 0.6) m, tool pointing down (rotation
#   vector (0, pi, 0)), then a C2 spline through four more poses 4 s apart
#   (at rest at both ends, back at the start at 18 s):
#     (0.45, 0.30, 0.70) m, tilted 0.4 rad about world x;
#     (0.60, 0.00, 0.50) m, turned 0.6 rad about world z;
#     (0.50, -0.20, 0.65) m, tilted -0.3 rad about x and turned -0.4 rad about z;
#     (0.50, 0.10, 0.60) m, pointing down again.
#   The attitude moves along the geodesic between successive poses (a
#   smoothstep in time, at rest at each pose), so the angular velocity fed
#   forward is the target's own (up to 0.2 rad/s); the position peaks at about
#   0.08 m/s.
# - obstacle 1 (sphere, r = 40 mm): from behind the arm, (-0.30, -0.035, 0.77) m
#   at 2 s along +x, past the elbow (joint 4) at 6 s, 0.10 m from its axis on
#   the -y side (where the elbow is at 6 s when the arm tracks WITHOUT
#   obstacles; 0.11 m is the sum of the radii, so it hits the link), then up
#   and away to (0.10, -0.035, 1.10) m at 10 s (0.1 m/s at the elbow);
# - obstacle 2 (sphere, r = 40 mm): from behind the arm, (-0.20, 0.10, 0.74) m
#   at 9 s along +x, past the elbow at 13 s 0.10 m from its axis on the +y
#   side, then up and away to (0.18, 0.10, 1.10) m at 17 s.
#   Both come at the elbow from the side towards which it can swing without
#   moving the tool (the self-motion of a 7-joint arm holding a 6-D pose:
#   the elbow about the shoulder-wrist line), so the null-space push of
#   eq. 3 has room to act.
# So without avoidance both spheres hit the arm (try '{planner: {avoidance:
# false}}'); with it they pass.
#
# Gains: Table 2 as in iiwa_static, with eta_p raised from 0.05 to 0.15. The
# error dynamics that the super-twisting law enforces are alpha = 0, i.e.
# eta_d edot + eta_p e = 0: a time constant eta_d / eta_p, 1 s with Table 2.
# A target that moves at 0.08 m/s and turns at 0.2 rad/s is tracked with the
# feed-forward, but every change of its velocity is caught up with that time
# constant; 1/3 s keeps the tracking error of the position within a few mm
# (measured: see README). damping: variable (the unit-free damping, zero away
# from singularities) was used for every run of this file; the constant
# lambda^2 was not compared here.
#
# Avoidance: the damper form (the default; docs/AVOIDANCE.md): velocity dampers
# as constraints of a small QP on the planned motion. d_m = 0.12 m and
# priority_fraction = 0.15 are the robust form's (eq. 3), kept so that
# '{planner: {avoidance_form: robust}}' runs what this file shipped with: the push
# starts 120 mm from a link and avoidance takes priority over tracking only inside
# 18 mm (with a one-dimensional null space the push needs room to swing the elbow
# away before the sphere is close; the defaults 80 mm, 0.5 with sphere 1 on an
# earlier path dragged the tool by up to 40 mm, 10.3 mm RMS).
#
# Measured (a scripted scenario; the obstacle paths were tuned on it with the
# robust form, so it is not a held-out result):
# - damper form (shipped, with its defaults: a row per link-obstacle pair, the
#   self-collision rows and the braking barrier tied to the arm's capacity): no
#   collision (min clearance 11.5 mm), tracking error while the target moves
#   2.6 mm RMS, 8.2 mm max (the constant braking profile: 11.1 mm, 2.6 / 8.2 mm);
# - robust form: no collision (min clearance 11.6 mm), 4.4 mm RMS, 13.9 mm max;
# - '{planner: {avoidance: false}}': the arm is hit (min clearance -14.9 mm) and
#   tracks within 1.4 mm RMS.
#
# iiwa_static's two additions (integral_anti_windup, joint_centering_speed_rad_s)
# are left off here: this scenario was tuned without them, and with them (robust
# form) it is still collision-free but with less margin (min clearance 10.3 mm,
# tracking 4.7 mm RMS, 18.9 mm max while the target moves).
# The planner's defaults (stap_drake.scenario.presets); the planner fields below
# pin what this scenario's documented results rely on.
preset: recommended
model: iiwa14
q0_deg: [22.3, 15.8, -14.3, -80.1, 3.9, 84.5, 8.2]
duration_s: 20.0
target:
  motion: !Waypoints
    start_time_s: 2.0
    times_s: [0.0, 4.0, 8.0, 12.0, 16.0]
    points: [[0.50, 0.10, 0.60, 0.0, 3.14159265, 0.0],
             [0.45, 0.30, 0.70, 0.0, 3.0790, 0.6241],
             [0.60, 0.00, 0.50, -0.9284, 3.0013, 0.0],
             [0.50, -0.20, 0.65, -0.6057, -2.9882, 0.4516],
             [0.50, 0.10, 0.60, 0.0, 3.14159265, 0.0]]
obstacles:
  - name: sphere1
    shape: !Sphere {radius_m: 0.04}
    motion: !Waypoints
      start_time_s: 2.0
      times_s: [0.0, 4.0, 8.0]
      points: [[-0.30, -0.035, 0.77], [0.10, -0.035, 0.77], [0.10, -0.035, 1.10]]
  - name: sphere2
    shape: !Sphere {radius_m: 0.04}
    motion: !Waypoints
      start_time_s: 9.0
      times_s: [0.0, 4.0, 8.0]
      points: [[-0.20, 0.10, 0.74], [0.18, 0.10, 0.74], [0.18, 0.10, 1.10]]
planner:
  law: sta_tanh
  form: robust
  k_a: 25.0
  k_r: 1.0
  rho: 15.0
  eta_p: 0.15
  eta_d: 0.05
  lambda_sq: 0.01
  damping: variable
  epsilon: 3.0
  task_length_unit_m: 0.001
  d_m_m: 0.12
  priority_fraction: 0.15
  period_s: 0.001
  avoidance: true
  avoidance_form: damper

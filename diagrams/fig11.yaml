# Paper Fig. 11-12: tracking a moving object among two moving obstacles,
# Table 3 parameters. Lengths in m (gains act on mm: task_length_unit_m).
#
# Motions (the paper does not give them; chosen so that both obstacles cross
# the arm's workspace into where the arm is):
# - object: static at (210, 316) mm for 6.5 s, then a circle of radius 40 mm
#   (period 12 s) about (170, 316) mm, i.e. it starts moving from its
#   static position with a smooth 1 s speed ramp;
# - obstacle 1 (r = 10 mm): from (416, -172) mm (beside link 5 at the start)
#   to (277, 196) mm at 9 s, which is where the middle of link 5 is at 9 s
#   when the arm tracks WITHOUT avoidance, then out again through
#   (420, 330) mm at 16 s to (470, 480) mm at 25 s;
# - obstacle 2 (r = 10 mm): from (106, 164) mm (on the line from the base to
#   the object), static for 4 s, then to (226, 28) mm at 13 s, the middle of
#   link 3 at 13 s without avoidance, and back out to (60, 260) mm at 21 s.
# So without avoidance both obstacles hit the arm (try the override
# '{planner: {avoidance: false}}'); with it they pass.
#
# Avoidance: the damper form (docs/AVOIDANCE.md), which keeps tracking while the
# obstacles pass (collision-free, tracking RMS at most 5 mm). The robust form of the
# paper's eq. 3 is one override away: '{planner: {avoidance_form: robust}}'
# (collision-free, but dragged 0.1 m off).
# The planner's defaults (stap_drake.scenario.presets); the planner fields below
# pin what this scenario's documented results rely on.
preset: recommended
model: planar7
q0_deg: [-45, 12, 8, 25, 13, 25, 35]
duration_s: 25.0
track_attitude: false
target:
  motion: !Circle
    center: [0.170, 0.316, 0.0]
    radius_m: 0.040
    period_s: 12.0
    phase_rad: 0.0
    start_time_s: 6.5
    ramp_s: 1.0
obstacles:
  - name: obstacle1
    shape: !Sphere {radius_m: 0.010}
    motion: !Waypoints
      times_s: [0.0, 9.0, 16.0, 25.0]
      points: [[0.416, -0.172, 0.0], [0.277, 0.196, 0.0], [0.420, 0.330, 0.0],
               [0.470, 0.480, 0.0]]
  - name: obstacle2
    shape: !Sphere {radius_m: 0.010}
    motion: !Waypoints
      times_s: [0.0, 9.0, 17.0]
      points: [[0.106, 0.164, 0.0], [0.226, 0.028, 0.0], [0.060, 0.260, 0.0]]
      start_time_s: 4.0
planner:
  law: sta_tanh
  form: robust
  k_a: 19.0
  k_r: 0.31
  rho: 18.0
  eta_p: 0.05
  eta_d: 0.05
  lambda_sq: 3.0
  epsilon: 3.0
  task_length_unit_m: 0.001
  period_s: 0.001
  avoidance: true
  avoidance_form: damper
  d_m_m: 0.08
  damping: constant
hardware: !SimHardware {}

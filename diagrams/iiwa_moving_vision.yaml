# diagrams/iiwa_moving.yaml seen through a fixed RGB-D camera: the
# same target, spheres and planner (read that file's header for the motions
# and the gains), but the planner gets the camera's estimates, not the truth.
# The camera (Drake RgbdSensor colour + depth, RenderEngineVtk, 320 x 240 px,
# fov 0.75 rad, 30 frames/s, 6 levels of pixel noise, 1 mm depth noise) stands
# 1.5 m in front of the arm, to its -y side and above, looking at the elbow's
# region, so that the spheres passing the elbow on either side and the object
# under the tool are in view (the default spatial view, lower and further to
# the side, loses sphere 2 behind the arm). The object is a yellow sphere
# (r = 30 mm) 30 mm in front of the flange along the target's z axis; the
# detector finds it and the red and cyan spheres by colour, back-projects each
# centroid with its depth to the sphere's centre, and a constant-velocity
# Kalman filter per item gives the planner target position, velocity and the
# obstacles. The camera measures no attitude: the target's attitude and
# angular velocity are the script's. Metrics are against the truth.
# Measured with the robust form, before iiwa_moving.yaml moved to the damper form
# (20 s, this machine, one run; the view was picked from three
# rendered candidates, nothing else tuned): no collision, min clearance
# 12.1 mm (scripted: 11.6 mm); tracking vs truth while the target moves
# 6.8 mm RMS, 14.7 mm max (scripted 4.4 / 13.9 mm); object estimate error
# 2.8 mm RMS, 7.7 mm max; detection rate 100 % (obstacles 98.6 %).
# Swap back to the truth with --scenario-text '{perception: !Scripted {}}'.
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
perception: !Camera
  frame_rate_hz: 30.0
  width_px: 320
  height_px: 240
  fov_y_rad: 0.75
  position_m: [1.5, -0.6, 1.4]
  look_at_m: [0.25, 0.0, 0.7]
  up_hint: [0.0, 0.0, 1.0]
  pixel_noise_std: 6.0
  depth_noise_std_m: 0.001
  latency_s: 0.0
  filter: kalman
  seed: 0

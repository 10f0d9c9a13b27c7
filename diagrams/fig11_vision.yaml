# Paper Fig. 11-12 seen through a camera: the same object, obstacles
# and planner gains as diagrams/fig11.yaml (read its header for the motions), but the
# planner no longer gets the scripted truth. A fixed camera 1 m above the arm's
# plane renders the scene (Drake RgbdSensor, RenderEngineVtk, 320 x 240 px,
# about 3.3 mm per pixel on the plane, 30 frames/s, 6 levels of pixel noise);
# an OpenCV colour-blob detector finds the yellow object disc and the red and
# cyan obstacles in each frame; a constant-velocity Kalman filter per item turns
# the detections into the planner's target_pose, target_velocity and obstacles.
# Tracking error and clearance in summary.json are still measured against the
# truth; the estimate errors, detection rate and latency are added.
# Swap back to the truth with --scenario-text '{perception: !Scripted {}}'.
#
# The avoidance is fig11.yaml's damper form. Two things make it smooth on the
# estimates (docs/PERCEPTION.md, "Smoothness"): the camera blends each frame's
# correction in over the next frame (blend_corrections, on by default), and the
# sweep dampers are told the estimate's velocity noise
# (damper_obstacle_velocity_std_m_s, 10 mm/s: the Kalman filter's own steady-state
# velocity deviation at 30 Hz, 10.8 mm/s; 2.5 mm/s per axis measured against the
# truth), so their rows fade instead of switching where the noisy direction makes a
# side or a margin uncertain.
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
  damper_obstacle_velocity_std_m_s: 0.010
  d_m_m: 0.08
  damping: constant
hardware: !SimHardware {}
perception: !Camera
  frame_rate_hz: 30.0
  width_px: 320
  height_px: 240
  fov_y_rad: 0.75
  position_m: [0.2, 0.15, 1.0]
  look_at_m: [0.2, 0.15, 0.0]
  up_hint: [0.0, 1.0, 0.0]
  pixel_noise_std: 6.0
  latency_s: 0.0
  filter: kalman
  seed: 0

# Paper Fig. 9: as Fig. 8 (Table 2 parameters) with the classic sign STA, eq. 10.
# Lengths in m, angles in rad (q0 in deg). The gains act on task lengths in mm
# (planner.task_length_unit_m: 0.001): that is the unit in which the paper's
# Table 2 gives its published behaviour (see README, "Units").
# The planner's defaults (stap_drake.scenario.presets); the planner fields below
# pin what this scenario's documented results rely on.
preset: recommended
model: planar7
q0_deg: [-1, 5, 8, 10, 10, 20, 20]
duration_s: 20.0
track_attitude: true
target:
  motion: !Static
    position: [0.249, 0.279, 1.605]
planner:
  law: sta_sign
  form: robust
  k_a: 25.0
  k_r: 1.0
  rho: 15.0
  eta_p: 0.05
  eta_d: 0.05
  lambda_sq: 0.01
  epsilon: 3.0
  task_length_unit_m: 0.001
  period_s: 0.001
  damping: constant
hardware: !SimHardware
  plant_time_step_s: 0.001
  bus_period_s: 0.001

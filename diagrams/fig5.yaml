# Paper Fig. 5: static object, obstacle-free, position only; the set-up of the
# Fig. 5(b) sweep (influence of k_a): k_r 0.5, rho 20, eta_p 0.1, eta_d 0.1.
# The other panels change the fixed values (captions of Fig. 5(c)-(f)), e.g.
#   stap-drake sweep diagrams/fig5.yaml --param k_a=1,5,10,20 --out OUT/k_a
#   stap-drake sweep diagrams/fig5.yaml --scenario-text '{planner: {k_a: 5, k_r: 0.1}}' \
#       --param rho=1,5,10,20,30 --out OUT/rho
# (docs/REPRODUCTION.md lists all five commands). lambda^2 and epsilon as in
# Table 2. Lengths in m, angles in rad (q0 in deg). The gains act on task
# lengths in mm (planner.task_length_unit_m: 0.001), as in fig8.yaml.
# The planner's defaults (stap_drake.scenario.presets); the planner fields below
# pin what this scenario's documented results rely on.
preset: recommended
model: planar7
q0_deg: [-5, 5, 5, 10, 10, 20, 20]
duration_s: 20.0
track_attitude: false
target:
  motion: !Static
    # (x, y, phi): phi is not tracked (track_attitude: false).
    position: [0.249, 0.279, 0.0]
planner:
  law: sta_tanh
  form: robust
  k_a: 5.0
  k_r: 0.5
  rho: 20.0
  eta_p: 0.1
  eta_d: 0.1
  lambda_sq: 0.01
  epsilon: 3.0
  task_length_unit_m: 0.001
  period_s: 0.001
  damping: constant
hardware: !SimHardware
  plant_time_step_s: 0.001
  bus_period_s: 0.001

# The paper's spatial task (N = 6) on a 7-DoF KUKA LBR iiwa 14: from a folded
# posture to a static pose. Lengths in m, angles in rad (gains act on mm and
# rad: task_length_unit_m).
#
# - start: elbow folded (joint 4 at -110 deg), the tool 0.59 m in front of the
#   base, 0.35 m up, tilted 104 deg from vertical;
# - target: the tool at (0.5, 0.1, 0.6) m pointing straight down: the rotation
#   vector (0, pi, 0), i.e. half a turn about world y (the pose given in the
#   issue); 0.28 m and 1.3 rad from the start.
#
# Gains: the paper's Table 2, unchanged. With the position rows in mm and the
# attitude rows in rad (N = 6), ||alpha|| starts near 0.05 * 280 = 14, the
# same order as on the planar fig8 (13.8), so the S-function and the
# super-twisting gains see what they see on the planar arm, and the
# convergence is like fig8's (about 6 s to 1 mm). The limits (the iiwa's are
# 1.3-2.3 times lower than planar7's in speed and acceleration) are kept by
# limit shaping.
#
# Hardware: the default SimHardware, whose servo gains come from the model
# (stap_drake.models.SERVO_GAINS). The iiwa's links weigh 2-6 kg, so its
# simulated joint servos are stiffer than planar7's: 400 N m/rad and
# 8 N m s/rad would ring at about 2 Hz with a damping ratio near 0.1 and the
# arm would not follow the plan; 20000 N m/rad and 400 N m s/rad are about
# 20 Hz and well damped for the 1-3 kg m^2 the proximal joints see (a
# position-controlled iiwa is stiffer still). Gravity is compensated by the
# drivers, as on the robot.
#
# Two additions to the robust form, both off by default (the planar figures)
# and on for the spatial arm (tests/test_spatial_convergence.py has the
# diagnosis; stap_drake/numerics/core.py the derivations):
# - integral_anti_windup: z (the super-twisting integral) integrates only what
#   limit shaping lets through, so it does not wind up while a joint is held at
#   its speed limit and then stall the approach;
# - joint_centering_speed_rad_s: 0.3 rad/s at a limit, a gradient-projection
#   term in the task's null space that keeps the joints away from their limits;
#   it fades with the task error (joint_centering_settles, the default), so the
#   arm comes to rest at the target instead of creeping along its self-motion.
# A third, also off by default:
# - attitude_branch: joint_wrap: where the error's least-squares step would
#   take the joints past their limits while the flange (or the base) is
#   blocked at one, and the same pose with that joint one turn round is inside
#   them, the target is moved along that joint's orbit (a spin about its axis)
#   until the joint has gone round the other way (stap_drake/task/wrap.py).
#   joint_flip is that, and where two joints are blocked and no wrap helps, the
#   flip of a spherical triple (shoulder 1-2-3, elbow 3-4-5, wrist 5-6-7: the same
#   pose with the outer joints half a turn round and the middle one negated),
#   tracked as a moving target once the arm has stopped;
# - damping: error_scaled: Table 2's lambda^2 while |alpha| >= epsilon, scaled
#   down with the error below it, so the last hundredths of a radian along a
#   weak direction close at the undamped rate (stap_drake/numerics/core.py).
#   Here nothing is blocked: neither the wrap nor a flip starts.
# The planner's defaults (stap_drake.scenario.presets); the planner fields below
# pin what this scenario's documented results rely on.
preset: recommended
model: iiwa14
ee_frame: ee
q0_deg: [5, 35, -5, -110, 5, -40, 10]
duration_s: 15.0
target:
  motion: !Static {position: [0.5, 0.1, 0.6, 0.0, 3.14159265, 0.0]}
planner:
  law: sta_tanh
  form: robust
  k_a: 25.0
  k_r: 1.0
  rho: 15.0
  eta_p: 0.05
  eta_d: 0.05
  lambda_sq: 0.01
  epsilon: 3.0
  task_length_unit_m: 0.001
  integral_anti_windup: true
  joint_centering_speed_rad_s: 0.3
  attitude_branch: joint_flip
  damping: error_scaled
  period_s: 0.001

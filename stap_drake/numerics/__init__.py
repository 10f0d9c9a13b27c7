"""The planner's maths, from one source: the compiled functions are the implementation.

- :mod:`~stap_drake.numerics.jit`: ``njit`` with a cache keyed by every compiled module;
- :mod:`~stap_drake.numerics.linalg`: weighted damped least squares, projectors,
  variable damping, joint-limit weights;
- :mod:`~stap_drake.numerics.shaping`: limit shaping (acceleration bounds);
- :mod:`~stap_drake.numerics.escape`: the avoidance velocity (eq. 3) and its robust forms;
- :mod:`~stap_drake.numerics.qp`: the dense QP of the damper form;
- :mod:`~stap_drake.numerics.core`: one period of the method after the Drake calls;
- :mod:`~stap_drake.numerics.laws`: the control laws' documented scalar maths;
- :mod:`~stap_drake.numerics.stability`: the gain condition and Lyapunov bounds.
"""

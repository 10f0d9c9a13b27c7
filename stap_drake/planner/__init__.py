"""The STAP planner as a Drake LeafSystem (:class:`StapPlanner`), its parameters
(:class:`PlannerParams`, :mod:`stap_drake.planner.config`) and its diagnostics.

State, by kind (all of it in the Context):

- continuous ``[z, w]`` (2s): ``z`` integrates the switching term of the
  super-twisting law, ``w`` integrates ``u`` (eqs. 11-12);
- discrete ``q_d`` and ``qdot_d`` (s each), updated every ``period_s`` by
  eq. 14 and published through state output ports (``position_command``,
  ``velocity_command``), so the commands have no direct feedthrough from the
  measured state;
- discrete ``held`` ``[zdot, wdot, mode, fresh]`` (2s + 2): the derivatives
  of ``[z, w]`` that the period's one evaluation of the maths found, held
  over the period (``DoCalcTimeDerivatives`` returns them, as a controller
  holds its computed rates between samples); ``mode``: 0 = not yet seeded
  (waiting for a first valid status), 1 = planning, 2 = holding (stale or
  invalid status/inputs); ``fresh`` = 1 right after a seed or a resume
  (nothing planned yet to integrate);
- discrete ``diagnostics`` (``DiagnosticsLayout``): what that one evaluation
  found, published through a state output port, so a logger reads it
  without evaluating anything.
- discrete task state (``TaskSpace.state_size``, only where the task keeps
  one): the latched axis of the limit-aware attitude branch
  (``attitude_branch: limit_aware``) or the joint wrap's progress
  (``attitude_branch: joint_wrap``, ``joint_flip``), :mod:`stap_drake.task.spatial`; zeros
  after a seed or a hold.

One periodic (unrestricted) update every ``period_s`` evaluates the method's
maths exactly once. At ``t_k`` it reads the bus sample taken at ``t_(k-1)``,
when ``q_d`` took its current value, and the continuous ``[z, w](t_k)``. The
evaluation gives ``[zdot, wdot]``, held for ``[t_k, t_(k+1)]``; the
simulator's integrator carries ``[z, w]`` to ``t_(k+1)`` with them (exact for
any scheme, the rates being constant over the period). The commands for that
period come from the value the integral reaches at its end,
``w(t_(k+1)) = w(t_k) + period * wdot``: ``qdot_d = w(t_(k+1)) / eta_d`` and
``q_d + period * qdot_d`` (the semi-implicit Euler step that
:func:`shaping.acceleration_band` is derived for). The update is unrestricted,
so Drake applies it before the plant's and the bus's discrete updates of the
same instant.

Two forms are selectable (``PlannerParams.form``):

``literal``
    eqs. 1-14 as printed: ``beta = J* alpha + (I - J* J) v``,
    ``w' = u``, ``qdot_d = varrho w``.
``robust`` (default)
    three changes, each switchable on its own for measurement:

    1. *null-space damping*: ``beta = J* alpha + (I - J* J)(v - eta_d qdot)``.
       The paper replaces ``eta_d J* J qddot`` by ``eta_d qddot`` (it assumes
       ``J* J = I``); adding the null-space part of ``-eta_d qdot`` to the
       system error makes ``d beta / d qddot = -eta_d I`` hold exactly, so
       the super-twisting law also drives the null-space velocity to zero and
       the redundant joints stop drifting.
    2. *S-function off the output*: ``qdot_d = w / eta_d``, i.e. ``varrho``
       held at its saturation value ``1 / eta_d``. The literal
       ``qdot_d = varrho w`` shrinks the loop gain near the target and the
       error cycles; with ``w = eta_d qdot_d`` the identity ``u = eta_d qddot``
       of eq. 9 is exact.
    3. *limit shaping* (the anti-windup): the planned acceleration
       ``u / eta_d`` passes through a smooth S-shaped saturation into an
       interval that respects acceleration, velocity and position limits
       before it is integrated, so ``w`` cannot wind up. The interval is
       derived for this discrete integration (period and lag included, see
       :func:`shaping.acceleration_band`), so the commands never need clipping.
"""

__all__ = [
    "MODE_HOLDING",
    "MODE_PLANNING",
    "MODE_UNSEEDED",
    "DiagnosticsLayout",
    "PlannerParams",
    "StapPlanner",
]
_WHERE = {
    "MODE_HOLDING": "diagnostics",
    "MODE_PLANNING": "diagnostics",
    "MODE_UNSEEDED": "diagnostics",
    "DiagnosticsLayout": "diagnostics",
    "PlannerParams": "config",
    "StapPlanner": "system",
}


def __getattr__(name: str):
    # Resolved on first use, so that importing planner.config (the scenario does)
    # runs neither the system nor the compiled period.
    if name == "StapPlanner":
        from stap_drake.planner import system

        return system.StapPlanner
    if name in _WHERE:
        from stap_drake.planner import config, diagnostics

        return getattr(config if _WHERE[name] == "config" else diagnostics, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

"""Seeded families of obstacle crossings, to test and report avoidance.

Each crossing: the arm rests at a start configuration holding its
end-effector position (the target is static at the start pose, or moves on a
small circle with ``moving_target``); one or two spheres move on straight
lines through points of the arm's links, at speeds in ``speed_range``, from
any direction. The links, and for an arm other than the shipped ones the start
configuration, come from the arm's own chain (any model, planar or spatial, with
its ``ee_frame``). For a planar arm a line is kept only if the base and the end
effector lie on the same side of it: the arm can then always clear it by
reshaping in the null space (a line that separates the base from the held end
effector cuts every possible chain and cannot be avoided without giving up
the task). Every line keeps clear of the welded base and of the held end
effector, and every obstacle starts outside ``d_m`` of the arm.

A run lasts until the last obstacle has left the start posture's ``d_m`` + 2 cm
for good, plus ``RECOVERY_S``. Metrics per crossing (:func:`crossing_metrics`):
collision and minimum clearance (SceneGraph, at every log sample), maximum
tracking error, the time ``t_pass`` after which every obstacle stays beyond
``d_m`` (the obstacle has passed), the error ``RECOVERY_S`` after it, and the
recovery time (from ``t_pass`` until the error stays below ``RECOVERY_TOL_M``).

``stap-drake crossings --n N --seed S --speed MIN MAX [--obstacles K]
[--moving-target] [--model M [--ee-frame F]] [--laws ...] --jobs J --out DIR`` runs a family
on a process pool or a Dask cluster (the executors of the studies' command
line) and writes ``crossings.json``, ``crossings.md`` and ``crossings.png``.

- :mod:`~stap_drake.experiments.crossings.families`: the family's options and
  constants, and its seeded scenarios;
- :mod:`~stap_drake.experiments.crossings.geometry`: the obstacles' lines
  through the arm's links and which of them are kept;
- :mod:`~stap_drake.experiments.crossings.runs`: one crossing's run and its metrics;
- :mod:`~stap_drake.experiments.crossings.report`, ``plots``: the campaign's
  table and figure;
- :mod:`~stap_drake.experiments.crossings.campaign`: every crossing with every
  law, and what it writes.
"""

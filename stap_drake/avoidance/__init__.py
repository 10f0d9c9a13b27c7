"""Obstacle avoidance (eq. 3) with clearance from SceneGraph distance queries.

For every obstacle, SceneGraph gives the signed distance ``d`` between the
obstacle's collision geometry and the closest collision geometry of the arm,
with the witness point ``x_o`` on the arm. The plant gives the translational
Jacobian ``J_o`` of that point on its link. The push is eq. 3:

``v = k_o J_o* xdot_o``,  ``k_o = (d_m / d)^2 - 1`` for ``d < d_m``,

with ``xdot_o`` pointing from the obstacle to the arm and
``||xdot_o|| = max(escape_speed_factor ||xdot_obs||, min_escape_speed)``,
which is larger than the obstacle's speed as eq. 3 asks.

Everything is 3-D: witness points, normals, the 3 x s point Jacobians and
the obstacles' velocities. The escape direction is projected onto the
directions the arm can move its points in (an orthonormal basis ``B`` of
them: the plane z = 0 for the planar arm, R^3 for a spatial one), and the
numeric core gets ``B^T J_o`` and ``B^T xdot_o``: r = 2 rows per close point
for the planar arm, 3 for a spatial one, with no planar special case.

Several obstacles: the literal form sums the pushes of eq. 3 (each acting on
its own closest point); the robust form solves for all close points at once
with one stacked DLS inverse, so one push cannot drive another link into its
obstacle. The planner projects ``v`` into the task's null space.

``avoidance_form: literal`` uses eq. 3 as printed: ``k_o`` grows without bound
(inf at contact). ``robust`` (default) bounds ``k_o`` smoothly by
``max_avoidance_gain``, bounds ``||v||`` smoothly by
``max_avoidance_speed_rad_s`` and reports a *priority* ``gamma`` in [0, 1]
that rises from 0 at ``d = d_m / 2`` to 1 at contact: the planner then
blends from null-space avoidance (the paper) to avoidance over tracking,
since a null-space push alone cannot stop an obstacle that crosses the
end-effector's path.

The modules, lowest first:

- :mod:`.config`: the forms and the other choice lists, and the checks of the
  avoidance fields of ``PlannerParams``;
- :mod:`.world`: the arm and the obstacles as bodies of a plant (shared with
  :mod:`stap_drake.scene`);
- :mod:`.spheres`: closed-form clearance of spheres against the arm's shapes
  (compiled); :mod:`.query` builds its arrays; :mod:`.bounds`: the culling spheres;
- :mod:`.clearance`: the clearance model (SceneGraph queries, closest points);
- :mod:`.directions`: the arm's motion directions and the escape directions;
- :mod:`.limits`: one unit per kind of row (eq. 3's term, contact and sweep
  dampers);
- :mod:`.rows`: the builder that stacks them (:class:`.rows.AvoidanceRows`);
- :mod:`.forms`: :class:`.forms.Avoidance`, the forms as compositions of the limits,
  and :func:`.forms.make_avoidance`.
"""

"""The avoidance's limits: one small unit per kind of row.

Each unit returns its rows for the numeric core, which the builder
(:func:`stap_drake.avoidance.rows.stack_rows`) stacks into one
:class:`stap_drake.avoidance.rows.AvoidanceRows`:

- :mod:`.escape`: eq. 3's null-space term, literal or robust (escape rows
  ``J_o``, ``k_o xdot_o`` per close point, and the velocity they give);
- :mod:`.contact`: the contact dampers, one row ``G qdot >= h`` per close point;
- :mod:`.sweep`: the sweep dampers, rows that clear each obstacle's path ahead of it.

:mod:`.space` holds what they share: the directions the arm moves its points in
and the close points with their Jacobians in those directions.
"""

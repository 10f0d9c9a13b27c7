"""The layout of the vectors that cross the seams between the diagram's systems.

Every seam (source, perception, planner, baselines, scene) reads or writes the
``obstacles`` port in this layout, so it is defined once, below all of them.
"""

#: Size of one obstacle's entry on an ``obstacles`` port: p_WO (3), v_WO (3), radius.
OBSTACLE_STRIDE = 7

"""Where a crossing's obstacle goes: lines through the arm's links, kept or rejected.

A line is drawn through a point of a crossable link; it is rejected if no
method could avoid it with the end effector held (see :func:`_draw_line` and
:func:`_ray_crossings`).
"""

import numpy as np

OBSTACLE_RADIUS_M = 0.010

BASE_MARGIN_M = 0.06  # the obstacle's path keeps this far from the base


def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _line_distance(d, p, x):
    """Distance from point ``x`` to the line through ``p`` along unit ``d``."""
    r = np.asarray(x, dtype=float) - p
    return float(np.linalg.norm(r - np.dot(r, d) * d))


def _chain_points(kin, q0) -> np.ndarray:
    """The planar chain at ``q0`` as a polyline (x, y): the base, every joint, the end effector."""
    from stap_drake.models import PLANAR7_LINK_LENGTHS_M

    names = [f"link{i}" for i in range(1, len(PLANAR7_LINK_LENGTHS_M) + 1)]
    origins = kin.positions_of_points(q0, names, [[0.0, 0.0, 0.0]] * len(names))
    tip = kin.positions_of_points(q0, [names[-1]], [[PLANAR7_LINK_LENGTHS_M[-1], 0.0, 0.0]])
    return np.vstack([np.asarray(origins)[:, :2], np.asarray(tip)[:, :2]])


def _ray_crossings(chain, start, velocity) -> int:
    """How often the obstacle's path ahead of ``start`` (along ``velocity``) cuts the chain.

    With the base and the held end effector on one side of the line, the
    chain cuts the line an even number of times. Reshaping the chain moves
    these cuts along the line but cannot carry one past the obstacle (that
    would be a collision): two cuts can only vanish together, on the same
    side of the obstacle. So the crossing can be avoided with the end effector
    held only if the path ahead cuts the chain an even number of times; with
    an odd number the obstacle starts in a pocket of the chain, and it gets
    out only through the chain or by carrying the end effector across its
    path (no method can do that and track).
    """
    d = np.asarray(velocity, dtype=float) / np.linalg.norm(velocity)
    n = 0
    for a, b in zip(chain[:-1], chain[1:], strict=True):
        sa, sb = _cross(d, a - start), _cross(d, b - start)
        if sa == sb or np.sign(sa) == np.sign(sb):
            continue
        x = a + (b - a) * (sa / (sa - sb))  # where the segment meets the line
        if np.dot(x - start, d) > 0.0:
            n += 1
    return n


def _exit_time(clearance, q0, start, velocity, t_cross, d_clear=0.10):
    """When the obstacle has left the arm at ``q0`` for good (clearance above ``d_clear``).

    Sampled every 2 mm of travel from the crossed point until 0.5 m beyond it.
    """
    speed = float(np.linalg.norm(velocity))
    ts = t_cross + np.arange(0.0, 0.5, 0.002) / speed
    last = t_cross
    for t in ts:
        row = np.array([[*(start + velocity * t), *velocity, OBSTACLE_RADIUS_M]])
        if clearance.min_distance(q0, row) < d_clear:
            last = t
    return float(last + 0.002 / speed)


def _link_segments(plant, kin, q0, planar: bool, ee_frame: str = "ee"):
    """The crossable links at ``q0``: ``(frame name, length, p_start, p_end)``.

    Planar: links 2..6 (the redundant middle of the chain), by frame and length.
    Spatial: segments longer than 5 cm between consecutive body origins of the
    chain, without the first and the last (the base and the wrist).
    """
    from stap_drake.models import PLANAR7_LINK_LENGTHS_M

    if planar:
        return [(f"link{i}", PLANAR7_LINK_LENGTHS_M[i - 1], None, None) for i in range(2, 7)]
    segs = _chain_segments(plant, kin, q0, ee_frame)
    # Without the base, the wrist and what lies on the first joint's axis (the
    # first joint only spins it: nothing moves it out of a line that comes along it).
    segs = [seg for seg in segs[1:-1] if not _on_first_axis(plant, kin, q0, seg, ee_frame=ee_frame)]
    return segs if segs else _chain_segments(plant, kin, q0, ee_frame)


def _chain_segments(plant, kin, q0, ee_frame: str = "ee"):
    """Segments longer than 5 cm between consecutive body origins of the spatial chain."""
    names = [plant.get_body(i).name() for i in plant.GetBodyIndices(kin_instance(plant, ee_frame))]
    origins = kin.positions_of_points(q0, names, [np.zeros(3)] * len(names))
    return [
        (None, None, a, b)
        for a, b in zip(origins[:-1], origins[1:], strict=True)
        if np.linalg.norm(b - a) > 0.05
    ]


def _first_axis(plant, kin, q0, ee_frame: str = "ee"):
    """The first joint's axis at ``q0``: ``(point, unit direction)`` (world)."""
    from stap_drake.task.chain import serial_chain

    chain = serial_chain(plant, ee_frame)
    axis = np.asarray(chain.axis[0], dtype=float)
    X = np.asarray(chain.A[0], dtype=float)  # the first joint's frame on its parent
    return X[:3, 3], X[:3, :3] @ axis / np.linalg.norm(axis)


def _on_first_axis(plant, kin, q0, seg, tol=1e-3, ee_frame: str = "ee"):
    """Does the segment lie on the first joint's axis (within ``tol``, m)?"""
    o, u = _first_axis(plant, kin, q0, ee_frame)
    return all(_line_distance(u, o, x) < tol for x in (seg[2], seg[3]))


def _fixed_points(plant, kin, q0, n=20, ee_frame: str = "ee"):
    """Points of the spatial chain that no joint moves off the first joint's axis."""
    segs = [
        seg
        for seg in _chain_segments(plant, kin, q0, ee_frame)
        if _on_first_axis(plant, kin, q0, seg, ee_frame=ee_frame)
    ]
    return [a + f * (b - a) for _, _, a, b in segs for f in np.linspace(0.0, 1.0, n)]


def kin_instance(plant, ee_frame: str = "ee"):
    """The arm's model instance in a plant of the arm alone (the one holding ``ee_frame``)."""
    return plant.GetFrameByName(ee_frame).model_instance()


def _draw_line(rng, kin, links, ee, ee3, planar, q0, fixed=()):
    """One obstacle line ``(point, unit direction)`` through a link, or None (rejected)."""
    if planar:
        link = int(rng.integers(2, 7))
        frac = float(rng.uniform(0.2, 0.8))
        name, length, _, _ = links[link - 2]
        p = kin.positions_of_points(q0, [name], [[frac * length, 0, 0]])[0][:2]
        theta = float(rng.uniform(-np.pi, np.pi))
        d = np.array([np.cos(theta), np.sin(theta)])
        if np.sign(_cross(d, -p)) != np.sign(_cross(d, ee[:2] - p)):
            return None  # the line would separate base and end effector
        # Keep clear of the end effector (the tracking task's point) and of the
        # welded base (the root of link 1 cannot move): no method avoids those.
        if np.linalg.norm(p - ee[:2]) < 0.06 or abs(_cross(d, -p)) < BASE_MARGIN_M:
            return None
        return np.r_[p, 0.0], np.r_[d, 0.0]
    k = int(rng.integers(0, len(links)))
    frac = float(rng.uniform(0.2, 0.8))
    _, _, a, b = links[k]
    p = a + frac * (b - a)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    if np.linalg.norm(p - ee3) < 0.08 or _line_distance(d, p, np.zeros(3)) < BASE_MARGIN_M:
        return None
    # ... and of the links the first joint only spins (the iiwa14's link 1 on its axis).
    if any(_line_distance(d, p, x) < BASE_MARGIN_M for x in fixed):
        return None
    if _line_distance(d, p, ee3) < 0.06:
        return None
    return p, d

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


def chain_points(plant, kin, q0, ee_frame: str = "ee") -> np.ndarray:
    """The arm's chain at ``q0`` as a polyline (world, m): the origin of every body on
    the path from the world to ``ee_frame``'s body, then the end-effector frame's
    origin, each point once (coincident ones merged).

    It is read from the model (the joints' tree), so it is the same for the shipped
    arms and a user's: for planar7, the base, every joint and the tip of link 7.
    """
    from pydrake.multibody.tree import BodyIndex

    inboard = {}
    for j in plant.GetJointIndices():
        joint = plant.get_joint(j)
        inboard[int(joint.child_body().index())] = int(joint.parent_body().index())
    world = int(plant.world_body().index())
    body = int(plant.GetFrameByName(ee_frame).body().index())
    names = []
    while body != world:
        names.append(plant.get_body(BodyIndex(body)).name())
        if body not in inboard:  # a free root body: the chain starts there
            break
        body = inboard[body]
    names.reverse()
    pts = list(kin.positions_of_points(q0, names, [np.zeros(3)] * len(names)))
    pts.append(kin.positions_of_points(q0, [ee_frame], [np.zeros(3)])[0])
    out = [np.asarray(pts[0], dtype=float)]
    for x in pts[1:]:
        if np.linalg.norm(np.asarray(x) - out[-1]) > 1e-9:
            out.append(np.asarray(x, dtype=float))
    return np.asarray(out)


def _chain_points(plant, kin, q0, ee_frame: str = "ee") -> np.ndarray:
    """The planar chain at ``q0`` as a polyline (x, y) (see :func:`chain_points`)."""
    return chain_points(plant, kin, q0, ee_frame)[:, :2]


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


def _link_segments(plant, kin, q0, ee_frame: str = "ee"):
    """The crossable links at ``q0``: ``(p_start, p_end)`` pairs (world, m).

    Segments longer than 5 cm of the chain's polyline (:func:`chain_points`),
    without the first and the last (the base and the wrist, next to the held end
    effector) and without what lies on the first joint's axis (the first joint
    only spins it: nothing moves it out of a line that comes along it). For
    planar7 these are links 2 to 6.
    """
    segs = _chain_segments(plant, kin, q0, ee_frame)
    inner = [
        seg for seg in segs[1:-1] if not _on_first_axis(plant, kin, q0, seg, ee_frame=ee_frame)
    ]
    return inner if inner else segs


def _chain_segments(plant, kin, q0, ee_frame: str = "ee"):
    """Segments longer than 5 cm between consecutive points of the chain's polyline."""
    pts = chain_points(plant, kin, q0, ee_frame)
    return [(a, b) for a, b in zip(pts[:-1], pts[1:], strict=True) if np.linalg.norm(b - a) > 0.05]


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
    return all(_line_distance(u, o, x) < tol for x in seg)


def _fixed_points(plant, kin, q0, n=20, ee_frame: str = "ee"):
    """Points of the spatial chain that no joint moves off the first joint's axis."""
    segs = [
        seg
        for seg in _chain_segments(plant, kin, q0, ee_frame)
        if _on_first_axis(plant, kin, q0, seg, ee_frame=ee_frame)
    ]
    return [a + f * (b - a) for a, b in segs for f in np.linspace(0.0, 1.0, n)]


#: A start posture's end effector lies at least this share of the chain's length from
#: the base (no arm folded onto itself) ...
START_MIN_SPAN = 0.5
#: ... and no two links that do not share a joint come closer than this share of it.
START_MIN_GAP = 0.1


def start_posture(plant, kin, ee_frame: str = "ee", candidates: int = 256) -> np.ndarray:
    """A start posture for crossings, read from the arm's chain alone (rad).

    Among ``candidates`` postures drawn (with a fixed seed) in the middle half of
    every joint's range (a range wider than a turn counts as one turn), the one
    whose end effector can move fastest in its worst direction (the largest
    smallest singular value of the position Jacobian), so the arm is far from a
    singularity and has room to reshape around a crossing with its end effector
    held; the posture must be open (:data:`START_MIN_SPAN`,
    :data:`START_MIN_GAP`). The zero posture is taken if no candidate is.
    """
    n = plant.num_positions()
    lo = np.maximum(plant.GetPositionLowerLimits(), -np.pi)
    hi = np.minimum(plant.GetPositionUpperLimits(), np.pi)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    rows = 2 if kin.task_dim == 3 else 3  # the position rows of the task's Jacobian
    rng = np.random.default_rng(0)
    best, best_q = -1.0, np.clip(np.zeros(n), lo, hi)
    for _ in range(candidates):
        q = mid + 0.5 * half * rng.uniform(-1.0, 1.0, n)
        pts = chain_points(plant, kin, q, ee_frame)
        length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
        if length <= 0.0 or np.linalg.norm(pts[-1] - pts[0]) < START_MIN_SPAN * length:
            continue
        if _closest_links(pts) < START_MIN_GAP * length:
            continue
        sigma = float(np.linalg.svd(kin.pose_and_jacobian(q)[1][:rows], compute_uv=False)[-1])
        if sigma > best:
            best, best_q = sigma, q
    return best_q


def _closest_links(pts, samples: int = 8) -> float:
    """Smallest distance between two segments of the polyline that share no point (m)."""
    f = np.linspace(0.0, 1.0, samples)[:, None]
    segs = [a + f * (b - a) for a, b in zip(pts[:-1], pts[1:], strict=True)]
    gap = np.inf
    for i in range(len(segs)):
        for j in range(i + 2, len(segs)):
            d = np.linalg.norm(segs[i][:, None, :] - segs[j][None, :, :], axis=2)
            gap = min(gap, float(d.min()))
    return gap


def _draw_line(rng, links, ee, ee3, planar, base, fixed=()):
    """One obstacle line ``(point, unit direction)`` through a link, or None (rejected).

    Args:
        rng: the family's generator.
        links: the crossable segments (:func:`_link_segments`).
        ee: the end effector's pose at the start (task coordinates).
        ee3: its position, world.
        planar: lines in the arm's plane (xy), else in 3-D.
        base: the chain's first point (the welded base), world.
        fixed: points no joint moves off the first joint's axis (spatial).
    """
    k = int(rng.integers(0, len(links)))
    frac = float(rng.uniform(0.2, 0.8))
    a, b = links[k]
    p = a + frac * (b - a)
    if planar:
        p, o = p[:2], np.asarray(base, dtype=float)[:2]
        theta = float(rng.uniform(-np.pi, np.pi))
        d = np.array([np.cos(theta), np.sin(theta)])
        if np.sign(_cross(d, o - p)) != np.sign(_cross(d, ee[:2] - p)):
            return None  # the line would separate base and end effector
        # Keep clear of the end effector (the tracking task's point) and of the
        # welded base (the root of link 1 cannot move): no method avoids those.
        if np.linalg.norm(p - ee[:2]) < 0.06 or abs(_cross(d, o - p)) < BASE_MARGIN_M:
            return None
        return np.r_[p, 0.0], np.r_[d, 0.0]
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    if np.linalg.norm(p - ee3) < 0.08 or _line_distance(d, p, base) < BASE_MARGIN_M:
        return None
    # ... and of the links the first joint only spins (the iiwa14's link 1 on its axis).
    if any(_line_distance(d, p, x) < BASE_MARGIN_M for x in fixed):
        return None
    if _line_distance(d, p, ee3) < 0.06:
        return None
    return p, d

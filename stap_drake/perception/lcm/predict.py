"""The ``!Lcm`` source's outputs at the planner's time from its newest record, compiled.

:func:`record_numbers` takes a record's numbers out of its names once, when it arrives
(30 times a second); :func:`predict_into` writes the four outputs of one period from
them into one buffer (a thousand times a second), as the source's docstring
(:mod:`stap_drake.perception.lcm.source`) states them. Where this module and the source
disagree the source's docstring is the reference; ``tests/test_perception_lcm.py``
checks the outputs against it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stap_drake.numerics.jit import njit
from stap_drake.ports import OBSTACLE_STRIDE

#: How the target's pose is made (:func:`predict_into`'s ``mode``): given (held while
#: the stream is stale, or the arm's own pose before the target was ever seen), held
#: where last estimated (missed), or predicted on its velocity.
POSE_GIVEN, POSE_MISSED, POSE_PREDICTED = 0, 1, 2

#: An age (s) at or above which an item was never estimated.
NEVER_S = 1e5


@dataclass(frozen=True)
class RecordNumbers:
    """One record's numbers (read-only arrays): the target's position and velocity (3
    each), its age since detection (s) and seen flag; per obstacle its position and
    velocity (n x 3), speed (m/s), age (s, ``NEVER_S`` or more: never estimated),
    position uncertainty and radius (m) and seen flag."""

    p_t: np.ndarray
    v_t: np.ndarray
    target_age: float
    target_seen: float
    P: np.ndarray
    U: np.ndarray
    speed: np.ndarray
    age: np.ndarray
    sigma: np.ndarray
    radius: np.ndarray
    seen: np.ndarray


def _frozen(a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    a.setflags(write=False)
    return a


def record_numbers(values, target_keys, obstacle_keys) -> RecordNumbers:
    """The numbers of the record ``values`` (a name -> value mapping).

    Args:
        values: the decoded record.
        target_keys: the target's position and velocity names (two tuples of 3).
        obstacle_keys: per obstacle ``(position names, velocity names, age, sigma,
            radius, seen)``.
    """
    n = len(obstacle_keys)
    P = np.array([[values[k] for k in keys[0]] for keys in obstacle_keys]).reshape(n, 3)
    U = np.array([[values[k] for k in keys[1]] for keys in obstacle_keys]).reshape(n, 3)
    return RecordNumbers(
        p_t=_frozen([values[k] for k in target_keys[0]]),
        v_t=_frozen([values[k] for k in target_keys[1]]),
        target_age=float(values["target.age_s"]),
        target_seen=float(values["target.seen"]),
        P=_frozen(P),
        U=_frozen(U),
        # Each speed with np.linalg.norm of its own velocity.
        speed=_frozen([float(np.linalg.norm(u)) for u in U]),
        age=_frozen([values[keys[2]] for keys in obstacle_keys]),
        sigma=_frozen([values[keys[3]] for keys in obstacle_keys]),
        radius=_frozen([values[keys[4]] for keys in obstacle_keys]),
        seen=_frozen([values[keys[5]] for keys in obstacle_keys]),
    )


@njit(cache=True)
def predict_into(out, size, mode, pose, p_t, v_t, predict, script, script_pose,
                 script_velocity, P, U, speed, obs_age, sigma, radius, seen,
                 target_age, target_seen, age, stale, sigmas, cap):  # fmt: skip
    """The outputs ``[pose, velocity, obstacle rows, status]`` of one period into
    ``out``, which holds them before any estimate (velocity 0, the unseen obstacles'
    rows, the status ``[0, 1e6, ...]``); any non-finite entry is then 0.

    Args:
        out: the buffer (``2 size + OBSTACLE_STRIDE n + 2 + n``).
        size: the pose's size (3 planar, 6 spatial).
        mode: ``POSE_GIVEN`` (``pose``), ``POSE_MISSED`` or ``POSE_PREDICTED``.
        pose: the given pose (``size``; read for ``POSE_GIVEN`` only).
        p_t, v_t: the target's estimated position and velocity.
        predict: how far the items are predicted (s).
        script: whether the attitude and angular velocity are the script's
            (``script_pose[3:6]``, ``script_velocity[3:6]``).
        P, U, speed, obs_age, sigma, radius, seen: the obstacles'
            (:class:`RecordNumbers`).
        target_age, target_seen: the target's age since detection and seen flag.
        age: the record's age at the planner's time (s).
        stale: whether the stream is stale (items at rest, widened by ``cap``).
        sigmas: the uncertainty's multiple in the widening.
        cap: the widening's cap (m).
    """
    if mode == POSE_GIVEN:
        for k in range(size):
            out[k] = pose[k]
    elif mode == POSE_MISSED:
        for k in range(3):
            out[k] = p_t[k]
    else:
        for k in range(3):
            out[k] = p_t[k] + predict * v_t[k]
            out[size + k] = v_t[k]
    if script:
        for k in range(3, 6):
            out[k] = script_pose[k]
            out[size + k] = script_velocity[k]
    n = P.shape[0]
    at = 2 * size + OBSTACLE_STRIDE * n
    all_seen = target_seen > 0.5
    for i in range(n):
        if obs_age[i] >= NEVER_S:  # never estimated: its unseen row
            all_seen = False
            continue
        if stale:
            widen = cap
        else:
            # The travel not extrapolated (age beyond max_predict_s) is never capped,
            # and the obstacle keeps its velocity: an old estimate is not a static one.
            widen = min(sigmas * sigma[i] + speed[i] * age, cap) + speed[i] * (age - predict)
        r = 2 * size + OBSTACLE_STRIDE * i
        for k in range(3):
            out[r + k] = P[i, k] + predict * U[i, k]
            out[r + 3 + k] = 0.0 if stale else U[i, k]
        out[r + 6] = radius[i] + widen
        out[at + 2 + i] = obs_age[i] + age
        all_seen = all_seen and seen[i] > 0.5
    out[at] = 1.0 if (not stale and all_seen) else 0.0
    out[at + 1] = target_age + age
    for j in range(out.shape[0]):
        if not math.isfinite(out[j]):
            out[j] = 0.0

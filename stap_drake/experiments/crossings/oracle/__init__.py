"""The avoidability oracle: could any motion within the joint limits have kept clear?

For a run that collided, :func:`judge` takes the logged state ``(q, qdot)`` ``lead_s``
before the first contact and the obstacles' known future paths, and answers:

- ``True``: a motion from that state within the joint position, speed and
  acceleration limits (the model's, times the planner's ``limit_fraction``) keeps
  every clearance positive until the obstacles have left the arm's reach for good,
  found by trajectory optimization and certified by a dense check
  (:mod:`~.search`);
- ``False``: a proof that none does (:mod:`~.proof`: the obstacle meets a part of
  the arm that no joint moves, or every configuration the joints below it can reach
  in time collides), from that state or, where no motion was found, from a later
  one (0.75 or 0.5 s before the contact; the row's ``lead_s`` says which);
- ``"unknown"``: neither (the solver found no certified motion from any of its
  guesses: that is not a proof).

The arm is free to give up the tracking task: the question is whether the limits
allowed a clear motion at all, not whether the planner's law would find it. A motion
found is polished (solved again with the end effector's distance from its target as
the cost), and the row gives its largest tracking loss (``ee_deviation_m``): what
avoiding this contact cost the task at least as far as the oracle found.

- :mod:`~.scene`: the arm and the moving obstacles in SceneGraph;
- :mod:`~.proof`: the unavoidability proofs;
- :mod:`~.search`: the optimization and the certified check;
- :mod:`~.diagnosis`: where the contact was and what the arm could do there.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from stap_drake.experiments.crossings.oracle.diagnosis import contact_diagnosis
from stap_drake.experiments.crossings.oracle.proof import prove_unavoidable, reach_box
from stap_drake.experiments.crossings.oracle.scene import OracleScene
from stap_drake.experiments.crossings.oracle.search import Motion, search

__all__ = [
    "Limits",
    "OracleScene",
    "contact_diagnosis",
    "judge",
    "limits_of",
    "reach_box",
    "row_fields",
    "verdict_key",
]

#: The start state is taken this long before the first contact, s.
LEAD_S = 1.0
#: The motion's knots are this far apart, s; it comes to rest this long after the contact.
KNOT_S = 0.05
AFTER_S = 1.0
#: Where no motion is found, proofs are tried from the states this long before the contact, s.
PROOF_LEADS_S = (0.75, 0.5)


@dataclasses.dataclass(frozen=True)
class Limits:
    """Joint position, speed and acceleration limits (rad, rad/s, rad/s^2)."""

    lo: np.ndarray
    hi: np.ndarray
    vmax: np.ndarray
    amax: np.ndarray


def limits_of(scenario) -> Limits:
    """The limits the planner works within: the model's, speeds and accelerations times
    ``planner.limit_fraction``."""
    from stap_drake.hardware import make_controller_plant

    plant = make_controller_plant(scenario.model)
    f = scenario.planner.limit_fraction
    return Limits(
        plant.GetPositionLowerLimits(),
        plant.GetPositionUpperLimits(),
        f * plant.GetVelocityUpperLimits(),
        f * plant.GetAccelerationUpperLimits(),
    )


def gone_time(scenario, scene: OracleScene) -> float:
    """When every obstacle has left the arm's reach for good (straight lines; other motions
    and static obstacles: the end of the run), s."""
    from stap_drake.sources.config import ConstantVelocity

    reach = scene.arm_radius() + 0.05
    out = 0.0
    for o in scenario.obstacles:
        m = o.motion
        v = np.asarray(m.velocity, dtype=float)[:3] if isinstance(m, ConstantVelocity) else None
        if v is None or not np.any(v):
            out = max(out, float(scenario.duration_s))
            continue
        p = np.asarray(m.start, dtype=float)[:3]
        # |p + v tau|^2 = reach^2: the later root (or now, if it never comes within).
        a, b, c = v @ v, 2.0 * p @ v, p @ p - reach**2
        disc = b * b - 4 * a * c
        tau = (-b + np.sqrt(disc)) / (2 * a) if disc > 0 else 0.0
        out = max(out, float(m.start_time_s) + max(tau, 0.0))
    return out


def _guesses(log, t_s, q_s, v_s, N, limits, rng):
    """Initial guesses: the logged motion, braking to rest, and braking into random offsets."""
    t = np.asarray(log["t"])
    ts = t_s + KNOT_S * np.arange(N + 1)
    q_log = np.array([np.interp(ts, t, c) for c in np.asarray(log["q"]).T]).T
    v_log = np.array([np.interp(ts, t, c) for c in np.asarray(log["qdot"]).T]).T
    a_log = np.clip(np.diff(v_log, axis=0) / KNOT_S, -limits.amax, limits.amax)
    out = [("logged", Motion(t_s, KNOT_S, q_log, v_log, a_log))]

    def brake(offset):
        q, v, qs, vs, acc = np.array(q_s), np.array(v_s), [], [], []
        for k in range(N):
            s = 3 * (k / N) ** 2 - 2 * (k / N) ** 3
            goal = q_s + s * offset
            a = np.clip((goal - q) / KNOT_S**2 - 2 * v / KNOT_S, -limits.amax, limits.amax)
            qs.append(q.copy())
            vs.append(v.copy())
            acc.append(a)
            q, v = q + KNOT_S * v + 0.5 * KNOT_S**2 * a, v + KNOT_S * a
        return Motion(t_s, KNOT_S, [*qs, q], [*vs, np.zeros_like(v)], acc)

    out.append(("brake", brake(np.zeros_like(q_s))))
    for i in range(3):
        out.append((f"offset{i + 1}", brake(rng.uniform(-0.6, 0.6, size=len(q_s)))))
    return out


def _targets(scenario, log, ts) -> np.ndarray:
    """The end effector's logged target positions at ``ts`` (len(ts) x 3, m)."""
    t = np.asarray(log["t"], dtype=float)
    pose = np.asarray(log["target_pose"], dtype=float)
    cols = pose[:, :2] if scenario.model == "planar7" else pose[:, :3]
    out = np.zeros((len(ts), 3))
    for j in range(cols.shape[1]):
        out[:, j] = np.interp(ts, t, cols[:, j])
    return out


def _start(log, t_c, lead_s):
    """The logged state ``lead_s`` before ``t_c`` (at the log's start if earlier)."""
    t = np.asarray(log["t"], dtype=float)
    i = max(int(np.searchsorted(t, t_c - lead_s)), 0)
    return (
        float(t[i]),
        np.asarray(log["q"][i], dtype=float),
        np.asarray(log["qdot"][i], dtype=float),
    )


def judge(scenario, log, *, lead_s: float = LEAD_S, seed: int = 0) -> dict:
    """The oracle's verdict on a run's first contact (see the module's docstring).

    From the state ``lead_s`` before the contact: a proof (``False``), else a certified
    motion (``True``); without either, proofs from the states at :data:`PROOF_LEADS_S`
    before the contact (``False``: the contact was certain from then on; the row's
    ``lead_s`` says from when); else ``"unknown"``.

    Args:
        scenario: the crossing that was run.
        log: its log (``t``, ``q``, ``qdot``, ``clearance_true_m``).
        lead_s: the start state is taken this long before the contact, s.
        seed: seed of the random initial guesses.

    Returns:
        ``{"avoidable": True/False/"unknown"/None (no contact), "reason", "t_start_s",
        "t_contact_s", "lead_s", "contact" (:func:`contact_diagnosis`), ...}``.
    """
    t = np.asarray(log["t"], dtype=float)
    hit = np.flatnonzero(np.asarray(log["clearance_true_m"]) < 0.0)
    if not len(hit):
        return {"avoidable": None, "reason": "no contact"}
    wall = time.perf_counter()
    t_c = float(t[hit[0]])
    scene = OracleScene(scenario)
    base = limits_of(scenario)
    contact = contact_diagnosis(scene, base, log, hit[0])

    def limits_at(v_s):
        # The logged speed may sit a hair over the planner's share of the limit.
        return dataclasses.replace(base, vmax=np.maximum(base.vmax, np.abs(v_s)))

    def proof(lead):
        t_s, q_s, v_s = _start(log, t_c, lead)
        reason = prove_unavoidable(scene, limits_at(v_s), t_s, q_s, v_s, t_end=t_c + AFTER_S)
        return None if reason is None else {"avoidable": False, "reason": reason, "t_start_s": t_s}

    t_s, q_s, v_s = _start(log, t_c, lead_s)
    verdict = proof(lead_s)
    if verdict is None:
        N = int(np.ceil((t_c - t_s + AFTER_S) / KNOT_S))
        limits = limits_at(v_s)
        guesses = _guesses(log, t_s, q_s, v_s, N, limits, np.random.default_rng(seed))
        targets = _targets(scenario, log, t_s + KNOT_S * np.arange(N + 1))
        found = search(
            scene, limits, (t_s, q_s, v_s), guesses, gone_time(scenario, scene), targets=targets
        )
        if found["found"]:
            verdict = {
                "avoidable": True,
                "reason": f"a motion from the guess {found['guess']!r} keeps "
                f"{1e3 * found['min_clearance_m']:.1f} mm (certified dense check), the end "
                f"effector at most {1e3 * found['ee_deviation_m']:.0f} mm from its target",
                "min_clearance_m": found["min_clearance_m"],
                "ee_deviation_m": found["ee_deviation_m"],
                "t_start_s": t_s,
            }
        else:
            tried = ", ".join(found["tried"])
            for lead in (x for x in PROOF_LEADS_S if x < t_c - t_s):
                verdict = proof(lead)
                if verdict is not None:
                    verdict["reason"] += (
                        f"; from {t_s:.2f} s no proof, and no certified motion from the "
                        f"guesses {tried}"
                    )
                    break
            else:
                verdict = {
                    "avoidable": "unknown",
                    "reason": f"no proof, and no certified motion from the guesses {tried}",
                    "t_start_s": t_s,
                }
    return {
        **verdict,
        "t_contact_s": t_c,
        "lead_s": t_c - verdict["t_start_s"],
        "contact": contact,
        "wall_s": time.perf_counter() - wall,
    }


def verdict_key(scenario, log) -> str:
    """What the verdict depends on, hashed: the crossing (whichever law ran it) and the
    logged arm motion (``q`` to 1e-5 rad, ``qdot`` to 1e-4 rad/s, clearance to 1e-6 m).

    Two laws that left the arm in the same motion (e.g. two that never move it) get
    the same key; a motion that differs beyond the rounding gets another (a boundary
    straddled by the rounding only costs a second judgement).
    """
    import hashlib

    crossing = dataclasses.replace(scenario, planner=dataclasses.replace(scenario.planner, law=""))
    h = hashlib.sha256(repr(crossing).encode())
    for name, step in (("t", 1e-6), ("q", 1e-5), ("qdot", 1e-4), ("clearance_true_m", 1e-6)):
        h.update(np.round(np.asarray(log[name], dtype=float) / step).astype(np.int64).tobytes())
    return h.hexdigest()[:20]


def row_fields(scenario, log, collided: bool, cache_dir=None) -> dict:
    """A campaign row's ``avoidable`` (None without a collision) and ``oracle`` (the
    verdict's details). The oracle never fails a run: an error is an ``"unknown"``.

    With ``cache_dir`` a verdict is stored under :func:`verdict_key` and reused (its
    ``shared`` set true) for a run with the same crossing and logged motion, e.g. by
    another law: the judgement is a function of those alone.
    """
    if not collided:
        return {"avoidable": None, "oracle": None}
    cached = None
    if cache_dir is not None:
        import json
        import os
        from pathlib import Path

        cached = Path(cache_dir) / f"{verdict_key(scenario, log)}.json"
        try:
            verdict = {**json.loads(cached.read_text()), "shared": True}
            return {"avoidable": verdict["avoidable"], "oracle": verdict}
        except (OSError, ValueError, KeyError):
            pass  # not judged yet (or unreadable): judge it
    try:
        verdict = judge(scenario, log)
    except Exception as e:  # the run's figures stand without a verdict
        verdict = {"avoidable": "unknown", "reason": f"oracle failed: {type(e).__name__}: {e}"}
    if cached is not None and not verdict["reason"].startswith("oracle failed"):
        cached.parent.mkdir(parents=True, exist_ok=True)
        tmp = cached.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(verdict))
        os.replace(tmp, cached)  # atomic: a concurrent worker reads all or nothing
    return {"avoidable": verdict["avoidable"], "oracle": verdict}

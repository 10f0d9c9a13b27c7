"""Scripted sources: Drake primitives give the script's values, with no Python per period.

The primitives evaluate the script's own polynomials on the same breaks, so the
values agree bit for bit; only a circle or a moving spatial pose keeps Python.
"""

from pathlib import Path

import numpy as np
import pytest

import stap_drake.diagram as diagram_module
from stap_drake.scenario import load_scenario
from stap_drake.simulate import run_scenario
from stap_drake.sources.scripted import PrimitiveSource, ScriptedSource, make_scripted_source

DIAGRAMS = Path(__file__).resolve().parents[1] / "diagrams"

STATIC_WITH_OBSTACLE = """
obstacles:
  - motion: !Static {position: [0.3, 0.2, 0.0]}
    shape: {radius_m: 0.03}
"""


def _outputs(system, t):
    ctx = system.CreateDefaultContext()
    ctx.SetTime(t)
    return [
        system.GetOutputPort(n).Eval(ctx) for n in ("target_pose", "target_velocity", "obstacles")
    ]


MOVING_OBSTACLES = """
obstacles:
  - name: line
    motion: !ConstantVelocity {start: [0.3, -0.2, 0.0], velocity: [-0.05, 0.1, 0.0],
                               start_time_s: 1.5}
    shape: {radius_m: 0.02}
  - name: path
    motion: !Waypoints {times_s: [0.0, 2.0, 5.0], points: [[0.4, 0.0, 0.0], [0.2, 0.3, 0.1],
                        [0.1, 0.1, 0.0]], start_time_s: 0.7}
    shape: {radius_m: 0.01}
  - name: still
    motion: !Static {position: [0.3, 0.2, 0.0]}
    shape: {radius_m: 0.03}
"""

CIRCLING_OBSTACLE = """
obstacles:
  - name: circling
    motion: !Circle {center: [0.3, 0.1, 0.0], radius_m: 0.05, period_s: 4.0}
    shape: {radius_m: 0.02}
"""

SPATIAL_LINE_TARGET = """
target:
  motion: !ConstantVelocity {start: [0.5, 0.1, 0.6, 0.0, 3.1, 0.0],
                             velocity: [0.01, -0.02, 0.005, 0.1, 0.0, -0.05], start_time_s: 1.5}
"""

#: Times across every break of the scripts above (start, waypoints, end), exactly on
#: them and just either side, before the start and long after the end.
TIMES = sorted(
    {0.0, 0.7, 1.5, 2.7, 5.7, 30.0, -1.0}
    | {t + d for t in (0.7, 1.5, 2.7, 5.7) for d in (-1e-9, 1e-9)}
    | set(np.linspace(0.0, 8.0, 161))
)


@pytest.mark.parametrize(
    "name, text, python_parts",
    [
        ("fig8", STATIC_WITH_OBSTACLE, 0),
        ("iiwa_static", STATIC_WITH_OBSTACLE, 0),
        ("fig8", MOVING_OBSTACLES, 0),
        ("fig11", None, 1),  # its target circles
        ("fig8", CIRCLING_OBSTACLE, 1),
        # Spatial targets whose attitude moves on SO(3): Python for the attitude alone.
        ("iiwa_moving", None, 1),
        ("iiwa_static", SPATIAL_LINE_TARGET, 1),
    ],
)
def test_primitive_source_gives_the_scripted_values(name, text, python_parts):
    sc = load_scenario(DIAGRAMS / f"{name}.yaml", scenario_text=text)
    fast = make_scripted_source(sc.target, sc.obstacles)
    assert isinstance(fast, PrimitiveSource)
    assert fast.python_parts == python_parts
    ref = ScriptedSource(sc.target, sc.obstacles)
    motions = [o.motion for o in sc.obstacles] + [sc.target.motion]
    breaks = {m.start_time_s + t for m in motions for t in _times(m)}
    breaks |= {t + d for t in breaks for d in (-1e-9, 1e-9)}
    for t in sorted(set(TIMES) | breaks):
        for a, b in zip(_outputs(fast, t), _outputs(ref, t), strict=True):
            np.testing.assert_array_equal(a, b, err_msg=f"t = {t}")


def test_a_scripted_target_is_its_script_at_every_time_asked():
    """The source computes the target's pose and velocity once per time for both
    ports; asked in any order (forwards, the same time twice, one port alone, back in
    time, from another context), each port is still the script at that time."""
    from stap_drake.sources.motion import MotionFn

    sc = load_scenario(DIAGRAMS / "fig11.yaml")  # a circling target: the Python part
    source = ScriptedSource(sc.target, sc.obstacles)
    script = MotionFn(sc.target.motion)
    pose, vel = source.GetOutputPort("target_pose"), source.GetOutputPort("target_velocity")
    contexts = [source.CreateDefaultContext(), source.CreateDefaultContext()]
    asked = [(1.0, "pv"), (1.0, "vp"), (2.5, "v"), (2.5, "p"), (0.3, "p"), (7.0, "pv")]
    asked += [(0.3, "v"), (7.0, "v")]
    for k, (t, ports) in enumerate(asked):
        ctx = contexts[k % 2]
        ctx.SetTime(t)
        want = script(t)
        for port in ports:
            got = (pose if port == "p" else vel).Eval(ctx)
            np.testing.assert_array_equal(got, want[0 if port == "p" else 1], err_msg=f"{t}")


def _times(motion):
    """The break times of a motion relative to its start (none for a static one)."""
    return getattr(motion, "times_s", [0.0]) if hasattr(motion, "start_time_s") else []


def test_constant_velocity_moves_from_its_start_on():
    """Right-continuous, as Drake's trajectories are: at rest before the start time,
    moving at the start itself."""
    sc = load_scenario(DIAGRAMS / "fig8.yaml", scenario_text=MOVING_OBSTACLES)
    source = make_scripted_source(sc.target, sc.obstacles)
    rows = _outputs(source, np.nextafter(1.5, 0.0))[2]
    np.testing.assert_array_equal(rows[:7], [0.3, -0.2, 0.0, 0.0, 0.0, 0.0, 0.02])
    rows = _outputs(source, 1.5)[2]
    np.testing.assert_array_equal(rows[:7], [0.3, -0.2, 0.0, -0.05, 0.1, 0.0, 0.02])
    rows = _outputs(source, 2.5)[2]
    np.testing.assert_allclose(rows[:7], [0.25, -0.1, 0.0, -0.05, 0.1, 0.0, 0.02], atol=1e-12)


def test_fig11_diagram_sees_the_scripted_motions():
    """In the closed loop, the obstacle rows and the target the planner was given
    (logged at every period) are the script's at the logged times, bit for bit.
    Closed-loop joint trajectories are not compared across runs in one process: fig11
    starts with obstacle 1 3.6 mm from link 5, where last-bit differences left by
    earlier runs in the process grow to 4e-4 rad within 34 ms, whichever source is
    used (see the fig11 fixture in tests/test_obstacles.py)."""
    sc = load_scenario(DIAGRAMS / "fig11.yaml", scenario_text="{duration_s: 1.0}")
    sc.obstacles[1].motion.start_time_s = 0.5  # obstacle 2 starts moving inside the run
    log = run_scenario(sc, None, progress=False)["log"]
    ref = ScriptedSource(sc.target, sc.obstacles)
    ctx = ref.CreateDefaultContext()
    moved = 0.0
    for k, t in enumerate(log["t"]):
        ctx.SetTime(t)
        np.testing.assert_array_equal(log["obstacles"][k], ref.GetOutputPort("obstacles").Eval(ctx))
        np.testing.assert_array_equal(
            log["target_pose"][k], ref.GetOutputPort("target_pose").Eval(ctx)
        )
        moved = max(moved, float(np.abs(log["obstacles"][k] - log["obstacles"][0]).max()))
    assert moved > 0.01  # the obstacles did move during the run


def test_fig8_runs_the_same_with_either_source(monkeypatch):
    """The closed loop is bit-identical: the source is only a cheaper implementation."""
    sc = load_scenario(DIAGRAMS / "fig8.yaml", scenario_text="{duration_s: 0.5}")
    fast = run_scenario(sc, None, progress=False)["log"]
    monkeypatch.setattr(
        diagram_module,
        "make_perception",
        lambda perception, target, obstacles, plant, **_: ScriptedSource(target, obstacles),
    )
    ref = run_scenario(sc, None, progress=False)["log"]
    for key in ("q", "q_d", "qdot_d"):
        np.testing.assert_array_equal(fast[key], ref[key])


def _motions():
    from stap_drake.sources.config import Circle, ConstantVelocity, Static

    return {
        "planar circle": Circle(
            center=[0.2, 0.3, 0.0], radius_m=0.04, period_s=4.0, start_time_s=1.0, phase_rad=0.3
        ),
        "tilted circle": Circle(
            center=[0.5, 0.1, 0.6],
            radius_m=0.1,
            period_s=5.0,
            start_time_s=0.5,
            ramp_s=2.0,
            normal=[1.0, 0.2, 0.3],
        ),  # fmt: skip
        "constant velocity": ConstantVelocity(
            start=[0.1, 0.2, 0.3], velocity=[0.01, -0.02, 0.0], start_time_s=2.0
        ),
        "static": Static(position=[0.1, 0.2, 0.3]),
    }


@pytest.mark.parametrize("name", list(_motions()))
def test_a_motion_is_a_function_of_time_alone(name):
    """A motion works out its constant parts once (its arrays, a circle's plane); what
    it returns is the caller's to keep: changing a returned array in place changes
    nothing the motion returns later. The velocity is the position's time derivative
    (central difference over 1 us: truncation ~1e-12 m/s at these speeds and
    curvatures, rounding ~1e-10 m/s, so 1e-8 m/s); a circle stays on its circle."""
    from stap_drake.sources.motion import MotionFn

    m = _motions()[name]
    fn = MotionFn(m)
    times = np.linspace(0.0, 9.0, 37) + 0.0123
    first = [tuple(x.copy() for x in fn(t)) for t in times]
    for t in times:  # scribble over what it returned
        p, v = fn(t)
        p += 1.0
        v -= 1.0
    h = 1e-6
    for t, (p0, v0) in zip(times, first, strict=True):
        p, v = fn(t)
        np.testing.assert_array_equal(p, p0, err_msg=f"t = {t}")
        np.testing.assert_array_equal(v, v0, err_msg=f"t = {t}")
        fd = (fn(t + h)[0] - fn(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(v, fd, atol=1e-8, err_msg=f"t = {t}")
        if "circle" in name:
            c = np.asarray(m.center, dtype=float)
            assert abs(np.linalg.norm(p - c) - m.radius_m) < 1e-12
            if len(c) == 3:
                n = np.asarray(m.normal, dtype=float)
                assert abs(np.dot(p - c, n / np.linalg.norm(n))) < 1e-12


@pytest.mark.parametrize(
    "name, text", [("iiwa_moving", None), ("iiwa_static", SPATIAL_LINE_TARGET)]
)
def test_a_moving_spatial_target_runs_python_only_for_its_attitude(name, text):
    """Its position is polynomial in time: a Drake TrajectorySource gives it, and only
    the attitude (on SO(3)) is an AttitudeSource; no ScriptedSource is left."""
    sc = load_scenario(DIAGRAMS / f"{name}.yaml", scenario_text=text)
    fast = make_scripted_source(sc.target, sc.obstacles)
    names = {sys.get_name(): type(sys).__name__ for sys in fast.GetSystems()}
    assert names["target_position"] == "TrajectorySource"
    assert names["target_attitude"] == "AttitudeSource"
    assert "ScriptedSource" not in names.values()

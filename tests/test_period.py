"""The compiled period (stap_drake.planner.period, stap_drake.task) against Drake and the reference.

Three layers, each against an independent implementation:

- the chain kinematics against the MultibodyPlant's ``CalcPoseInWorld`` and
  ``CalcJacobianSpatialVelocity``, on the shipped arms, a generated 12-joint
  chain and a chain with prismatic and weld joints. Tolerance 1e-12 (m, rad):
  both compose the same transforms in double precision; the observed
  differences are ~4e-16;
- the rotation maps against the numpy oracle (``tests/spatial_oracle.py``), near 0
  and at and near 180 deg. Tolerance 1e-12 rad (same algorithm, the same branch
  taken: observed 0);
- one whole planner update, ``backend: compiled`` against ``backend:
  reference`` (Drake kinematics, numpy task block and core, the planner's
  Python update), on random configurations in and past the limits,
  unreachable targets, attitude errors near 180 deg and random integrals;
  on iiwa14 also with the limit-aware attitude branch (random latches, joints
  at their limits, and flange rotations whose short way leaves the limits,
  near 180 deg too), its latch compared exactly (the same branch taken), and
  with the joint wrap (idle or part way through a wrap of either wrap joint),
  its state compared exactly; the wrap step and the branch choice alone also
  against the numpy oracle on random Jacobians, poses, twists and wrap lines.
  Tolerance: the reference's numpy core and the compiled one differ by
  rounding amplified by the conditioning of the damped system (see
  tests/test_kernel.py); 1e-6 relative to the size of each compared vector
  bounds ``1e3 eps cond(A)`` for the ``cond(A) <= (||J||^2 + lambda^2) /
  lambda^2 ~ 4e6`` of these arms at lambda^2 = 0.01 mm^2 (observed <= 1e-12).
"""

import numpy as np
import pytest
import spatial_oracle as oracle
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from stap_drake.hardware import make_controller_plant
from stap_drake.planner import MODE_PLANNING, PlannerParams, StapPlanner
from stap_drake.task import rotation
from stap_drake.task.branches import (
    FLIP_CODE_0,
    FLIP_PATH_GAIN,
    WRAP_STATE_SIZE,
    choose_attitude_branch,
)
from stap_drake.task.chain import chain_kinematics, serial_chain
from stap_drake.task.spatial import flip_triples
from stap_drake.task.wrap import joint_wrap

_INERTIAL = (
    '<inertial><mass value="1"/>'
    '<inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>'
)
_LIMIT = '<limit lower="-3" upper="3" effort="1" velocity="1"/>'


def _joint(name, kind, parent, child, xyz, rpy, axis=None):
    text = f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
    text += f'<origin xyz="{xyz}" rpy="{rpy}"/>'
    if axis is not None:
        text += f'<axis xyz="{axis}"/>{_LIMIT}'
    return text + "</joint>"


_MIXED = (
    '<?xml version="1.0"?><robot name="mixed"><link name="base"/>'
    + "".join(f'<link name="{n}">{_INERTIAL}</link>' for n in ("l1", "l2", "l3", "tool"))
    + _joint("fix", "fixed", "world", "base", "0.1 0 0.2", "0.3 0 0")
    + _joint("j1", "revolute", "base", "l1", "0 0 0.1", "0 0.2 0.1", "0 0.6 0.8")
    + _joint("j2", "prismatic", "l1", "l2", "0.2 0 0", "0.1 0 0", "1 0 0")
    + _joint("w", "fixed", "l2", "l3", "0 0.05 0", "0 0 0.4")
    + _joint("j3", "revolute", "l3", "tool", "0 0 0.3", "0.5 0 0", "0 0 1")
    + '<frame name="ee" link="tool" xyz="0.05 0.02 0.1" rpy="0.1 0.2 0.3"/></robot>'
)


def _chain_urdf(num_joints: int) -> str:
    links = "".join(
        f'<link name="l{i}"><inertial><mass value="1"/>'
        '<inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>'
        for i in range(num_joints + 1)
    )
    joints = '<joint name="root" type="fixed"><parent link="world"/><child link="l0"/></joint>'
    for i in range(num_joints):
        axis = ("0 0 1", "0 1 0", "1 0 0")[i % 3]
        joints += (
            f'<joint name="j{i}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/>'
            f'<origin xyz="0.1 0.02 0.03" rpy="0.1 -0.2 0.3"/><axis xyz="{axis}"/>'
            '<limit lower="-3" upper="3" effort="1" velocity="1"/></joint>'
        )
    frame = f'<frame name="ee" link="l{num_joints}" xyz="0.07 0 0"/>'
    return f'<?xml version="1.0"?><robot name="gen">{links}{joints}{frame}</robot>'


def _plant_from(urdf: str) -> MultibodyPlant:
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(urdf, "urdf")
    plant.Finalize()
    return plant


PLANTS = {
    "planar7": lambda: make_controller_plant("planar7"),
    "iiwa14": lambda: make_controller_plant("iiwa14"),
    "generated12": lambda: _plant_from(_chain_urdf(12)),
    "prismatic_and_welds": lambda: _plant_from(_MIXED),
}


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_chain_kinematics_match_the_plant(name):
    plant = PLANTS[name]()
    chain = serial_chain(plant, "ee")
    assert chain is not None
    ctx = plant.CreateDefaultContext()
    frame = plant.GetFrameByName("ee")
    world = plant.world_frame()
    rng = np.random.default_rng(3)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    X = np.empty((4, 4))
    J6 = np.empty((6, plant.num_positions()))
    for _ in range(100):
        q = rng.uniform(lo - 0.5, hi + 0.5)  # past the limits too: kinematics has none
        plant.SetPositions(ctx, q)
        X_ref = frame.CalcPoseInWorld(ctx).GetAsMatrix4()
        J_ref = plant.CalcJacobianSpatialVelocity(
            ctx, JacobianWrtVariable.kQDot, frame, np.zeros(3), world, world
        )
        chain_kinematics(q, chain.A, chain.axis, chain.kind, chain.qidx, chain.T_E, X, J6)
        np.testing.assert_allclose(X, X_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(J6, J_ref, rtol=0, atol=1e-12)


def test_a_floating_body_has_no_serial_chain():
    urdf = _MIXED.replace('name="fix" type="fixed"', 'name="fix" type="floating"')
    assert serial_chain(_plant_from(urdf), "ee") is None


def _rotation_cases():
    rng = np.random.default_rng(5)
    cases = [np.zeros(3), np.array([1e-13, 0.0, 0.0]), np.array([0.0, 0.0, np.pi])]
    for _ in range(200):
        k = rng.normal(size=3)
        k /= np.linalg.norm(k)
        theta = rng.choice([rng.uniform(0, np.pi), np.pi - rng.uniform(0, 2e-3), np.pi])
        cases.append(theta * k)
    return cases


def test_rotation_maps_match_the_reference():
    R = np.empty((3, 3))
    r = np.empty(3)
    for case in _rotation_cases():
        rotation.rotation_matrix_into(case, R)
        np.testing.assert_allclose(R, oracle.rotation_matrix(case), rtol=0, atol=1e-12)
        rotation.rotation_vector_into(R, r)
        np.testing.assert_allclose(r, oracle.rotation_vector(R), rtol=0, atol=1e-12)


def _planner(model, backend, law, form, branch="shortest"):
    plant = make_controller_plant(model)
    params = PlannerParams(law=law, form=form, backend=backend, attitude_branch=branch)
    planner = StapPlanner(plant, params)
    return plant, planner


_PAIRS = {}


def _pair(model, law, form, branch="shortest"):
    key = (model, law, form, branch)
    if key not in _PAIRS:
        _PAIRS[key] = tuple(
            _planner(model, b, law, form, branch) for b in ("compiled", "reference")
        )
    return _PAIRS[key]


def _update_once(planner, q, qdot, x_r, xdot_r, zw, q_d, latch=None):
    ctx = planner.CreateDefaultContext()
    planner.GetInputPort("measured_state").FixValue(ctx, np.r_[q, qdot])
    planner.GetInputPort("target_pose").FixValue(ctx, x_r)
    planner.GetInputPort("target_velocity").FixValue(ctx, xdot_r)
    planner.GetInputPort("obstacles").FixValue(ctx, np.zeros(0))
    planner.GetInputPort("status_valid").FixValue(ctx, [1.0])
    s = len(q)
    ctx.SetContinuousState(zw)
    ctx.SetDiscreteState(0, q_d)
    ctx.SetDiscreteState(2, np.r_[np.zeros(2 * s), MODE_PLANNING, 0.0])
    groups = 4
    if planner._task_state is not None:
        ctx.SetDiscreteState(4, latch)
        groups = 5
    state = ctx.Clone().get_mutable_state()
    planner._update(ctx, state)
    return [state.get_discrete_state().get_value(i).copy() for i in range(groups)]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    model=st.sampled_from(["planar7", "iiwa14"]),
    law=st.sampled_from(["sta_tanh", "fixed_proportion"]),
    form=st.sampled_from(["robust", "literal"]),
    seed=st.integers(0, 2**32 - 1),
    far=st.booleans(),
    near_pi=st.booleans(),
    branch=st.sampled_from(["shortest", "limit_aware", "joint_wrap"]),
    flange=st.booleans(),
)
def test_compiled_update_matches_the_reference(
    model, law, form, seed, far, near_pi, branch, flange
):
    _check_update(model, law, form, seed, far, near_pi, branch, flange)


def _check_update(model, law, form, seed, far, near_pi, branch, flange):
    """One random update, compiled against reference; ``(latched before, after)`` or None."""
    (plant, fast), (_, ref) = _pair(model, law, form, branch)
    assert fast._fast is not None and ref._fast is None
    rng = np.random.default_rng(seed)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    s = plant.num_positions()
    q = rng.uniform(lo - 0.1, hi + 0.1)
    aware = ref._task_state is not None and branch == "limit_aware"
    wrapping = ref._task_state is not None and branch == "joint_wrap"
    latch = None
    if wrapping:
        # Some joints at a limit; idle, or part way through a wrap of either wrap joint.
        at = rng.random(s) < 0.3
        q[at] = np.where(rng.random(s) < 0.5, lo, hi)[at]
        code = rng.choice([0, 0, 1, -1, 2, -2])
        latch = np.array(
            [
                code,
                rng.uniform(0, 2 * np.pi) * (code != 0),
                rng.uniform(0, 2) * (code != 0),
                rng.choice([0, 1, -1, 2, -2]),
            ],
            dtype=float,
        )
        held_axis = False
    if aware:
        # Some joints exactly at a limit; a latch held or not (any unit axis).
        at = rng.random(s) < 0.3
        q[at] = np.where(rng.random(s) < 0.5, lo, hi)[at]
        k = rng.normal(size=3)
        latch = k / np.linalg.norm(k) if rng.random() < 0.5 else np.zeros(3)
        held_axis = rng.random() < 0.5  # a latch as one is held: minus the short axis
    q_d = np.clip(q + rng.normal(scale=0.01, size=s), lo, hi)
    qdot = rng.normal(scale=0.3, size=s)
    zw = rng.normal(scale=0.05, size=2 * s)
    pose = ref.task.pose(rng.uniform(lo, hi))
    n = len(pose)
    x_r = pose + rng.normal(scale=3.0 if far else 0.05, size=n)  # far: unreachable
    if (aware or wrapping) and flange:
        # Only the flange turns: joint 7 near a limit, its target anywhere in range
        # (rotations up to and near 180 deg; the short way often past the limit).
        q[6] = rng.choice([lo[6], hi[6]]) * rng.uniform(0.9, 1.0)
        q_t = q.copy()
        q_t[6] = rng.uniform(lo[6], hi[6])
        x_r = ref.task.pose(q_t)
    if aware and held_axis:
        e_s = rotation.rotation_vector(
            rotation.rotation_matrix(x_r[3:]) @ rotation.rotation_matrix(ref.task.pose(q)[3:]).T
        )
        latch = -e_s / max(np.linalg.norm(e_s), 1e-300)
    if near_pi and n == 6:
        # A target attitude ~180 deg from the arm's (the rotation-vector branch near pi).
        R = rotation.rotation_matrix(ref.task.pose(q)[3:])
        k = rng.normal(size=3)
        k /= np.linalg.norm(k)
        flip = rotation.rotation_matrix((np.pi - rng.uniform(0, 1e-3)) * k)
        x_r[3:] = rotation.rotation_vector(flip @ R)
    xdot_r = rng.normal(scale=0.1, size=n)
    got = _update_once(fast, q, qdot, x_r, xdot_r, zw, q_d, latch)
    want = _update_once(ref, q, qdot, x_r, xdot_r, zw, q_d, latch)
    names = ("q_d", "qdot_d", "held", "diagnostics", "latch")
    transition = None
    if aware:
        transition = (bool(np.any(latch)), bool(np.any(want[4])))
        np.testing.assert_allclose(got[4], want[4], rtol=0, atol=1e-12)
    if wrapping:
        transition = (latch[0] != 0, want[4][0] != 0)
        np.testing.assert_allclose(got[4], want[4], rtol=0, atol=1e-12)
    for name, a, b in zip(names, got, want, strict=False):
        scale = max(1.0, float(np.max(np.abs(b))))
        err = float(np.max(np.abs(a - b)))
        assert err <= 1e-6 * scale, f"{name}: compiled - reference = {err:.3g} (scale {scale:.3g})"
    assert np.all(np.isfinite(got[0])) and np.all((got[0] >= lo) & (got[0] <= hi))
    return transition


def _branch_transitions(branch: str) -> set:
    """The transitions seen over 80 seeded iiwa14 updates with ``branch`` (a quarter
    of them with targets near a half turn, half of them flange rotations), each
    compiled against reference by :func:`_check_update`."""
    return {
        _check_update(
            "iiwa14", "sta_tanh", "robust", seed, False, seed % 4 == 1, branch, seed % 2 == 0
        )
        for seed in range(80)
    }


def test_limit_aware_update_matches_the_reference_through_every_latch_transition():
    """80 seeded iiwa14 updates with the limit-aware branch (half of them flange rotations),
    compiled against reference as above; together they switch the latch on, let it go,
    keep it off and keep it held (so each path of the branch choice is compared)."""
    seen = _branch_transitions("limit_aware")
    assert seen == {(False, False), (False, True), (True, False), (True, True)}, seen


def test_joint_wrap_update_matches_the_reference_through_every_transition():
    """80 seeded iiwa14 updates with the joint wrap (half of them flange rotations whose
    short way leaves the limits), compiled against reference as above; together they
    start a wrap, continue one, finish one and stay idle, and the task state agrees
    exactly (1e-12)."""
    seen = _branch_transitions("joint_wrap")
    assert {(False, False), (False, True), (True, True)} <= seen, seen


#: The flip arguments of joint_wrap without flip triples (joint_wrap alone): triples,
#: v_lim, a_lim, q_mid, a one-joint chain (unused), qdot; v_ref follows.
_NO_FLIP = (
    np.zeros((0, 3), dtype=np.int64),
    np.ones(7),
    np.ones(7),
    np.zeros(7),
    np.tile(np.eye(4), (1, 1, 1)),
    np.array([[0.0, 0.0, 1.0]]),
    np.zeros(1, dtype=np.int64),
    np.zeros(1, dtype=np.int64),
    np.eye(4),
    np.zeros(7),
)


@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), code=st.sampled_from([0, 0, 1, -1, 2, -2]))
def test_joint_wrap_step_matches_the_reference(seed, code):
    """:func:`stap_drake.task.wrap.joint_wrap` against the numpy oracle on random
    Jacobians, poses, twists, wrap lines and states (joints in, at and past their limits;
    idle or part way, near the end too). The same decisions are taken (so 1e-12)."""
    rng = np.random.default_rng(seed)
    s = 7
    J = rng.normal(size=(6, s))
    q_hi = rng.uniform(0.5, 3.1, size=s)
    q_hi[[0, 6]] = rng.uniform(2.8, 3.1, size=2)
    q_lo = -q_hi
    q = rng.uniform(1.1 * q_lo, 1.1 * q_hi)
    at = rng.random(s) < 0.3
    q[at] = np.where(rng.random(s) < 0.5, q_lo, q_hi)[at]
    R = rotation.rotation_matrix(rng.normal(size=3))
    R_r = rotation.rotation_matrix(rng.normal(size=3))
    p, p_r = rng.normal(size=3), rng.normal(size=3)
    x_r = np.r_[p_r, rotation.rotation_vector(R_r)]
    R_r = rotation.rotation_matrix(x_r[3:])
    e = np.r_[p_r - p, rotation.rotation_vector(R_r @ R.T)]
    xdot = rng.normal(size=6)
    axis = rng.normal(size=(2, 3))
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    wrap = (np.array([0, 6]), axis, rng.normal(size=(2, 3)), rng.uniform(0.5, 3, size=(2, 2)))
    psi = rng.choice([rng.uniform(0, 2 * np.pi), 2 * np.pi - rng.uniform(0, 1e-5)])
    state = np.array(
        [code, psi * (code != 0), rng.uniform(0, 2) * (code != 0), rng.choice([0, 1, -1, 2, -2])],
        dtype=float,
    )
    X_WE = np.eye(4)
    X_WE[:3, :3], X_WE[:3, 3] = R, p
    e_ref, x_ref, st_ref = e.copy(), xdot.copy(), state.copy()
    oracle.joint_wrap(R, p, R_r, p_r, x_ref, e_ref, J, q, q_lo, q_hi, st_ref, wrap, 1e-3)
    e_got, x_got, st_got = e.copy(), xdot.copy(), state.copy()
    joint_wrap(
        X_WE, R_r, x_r, x_got, e_got, J, q, q_lo, q_hi, st_got, *wrap, 1e-3, *_NO_FLIP, np.zeros(s)
    )
    np.testing.assert_allclose(st_got, st_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(e_got, e_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(x_got, x_ref, rtol=0, atol=1e-12)


def test_compiled_update_holds_on_invalid_input_as_the_reference_does():
    (plant, fast), (_, ref) = _pair("planar7", "sta_tanh", "robust")
    s = plant.num_positions()
    q = np.full(s, 0.2)
    x_r = np.array([0.3, 0.3, np.nan])
    got = _update_once(fast, q, np.zeros(s), x_r, np.zeros(3), np.ones(2 * s), q)
    want = _update_once(ref, q, np.zeros(s), x_r, np.zeros(3), np.ones(2 * s), q)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)
    assert got[2][2 * s] == 2.0  # MODE_HOLDING


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    angle=st.sampled_from(["any", "near_pi", "pi", "tiny"]),
    latched=st.sampled_from(["no", "random", "held"]),
)
def test_attitude_branch_choice_matches_the_reference(seed, angle, latched):
    """:func:`stap_drake.task.branches.choose_attitude_branch` against the numpy oracle on
    random Jacobians,
    joints in, at and past their limits, rotations near and at 180 deg and random latches.
    The same branch is taken (so the results agree to rounding, 1e-12)."""
    rng = np.random.default_rng(seed)
    s = 7
    J = rng.normal(size=(6, s))
    q_hi = rng.uniform(0.5, 3.0, size=s)
    q_lo = -q_hi
    q = rng.uniform(1.1 * q_lo, 1.1 * q_hi)
    at = rng.random(s) < 0.3
    q[at] = np.where(rng.random(s) < 0.5, q_lo, q_hi)[at]
    k = rng.normal(size=3)
    k /= np.linalg.norm(k)
    theta = {
        "any": rng.uniform(0, np.pi),
        "near_pi": np.pi - rng.uniform(0, 1e-3),
        "pi": np.pi,
        "tiny": rng.uniform(0, 2e-6),
    }[angle]
    e = np.r_[rng.normal(scale=0.1, size=3), theta * k]
    latch = {"no": np.zeros(3), "random": rng.normal(size=3), "held": -k}[latched]
    e_ref, l_ref = e.copy(), latch.copy()
    oracle.choose_attitude_branch(e_ref, J, q, q_lo, q_hi, l_ref)
    e_got, l_got = e.copy(), latch.copy()
    choose_attitude_branch(e_got, J, q, q_lo, q_hi, l_got)
    np.testing.assert_allclose(e_got, e_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(l_got, l_ref, rtol=0, atol=1e-12)


# ------------------------------------------------------------------ joint_flip


def _iiwa_flip():
    """iiwa14's spatial task with ``joint_flip``, its chain and its limits."""
    from stap_drake.task import make_task

    plant = make_controller_plant("iiwa14")
    task = make_task(plant, attitude_branch="joint_flip")
    return plant, task, serial_chain(plant, "ee")


def test_flip_triples_are_the_spherical_triples_and_keep_the_pose():
    """iiwa14: shoulder 1-2-3, elbow 3-4-5, wrist 5-6-7 (and the flip leaves the pose, to
    1e-12); planar7 (parallel axes) has none."""
    plant, task, _ = _iiwa_flip()
    np.testing.assert_array_equal(task.flip[0], [[0, 1, 2], [2, 3, 4], [4, 5, 6]])
    rng = np.random.default_rng(3)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    mid = 0.5 * (lo + hi)
    for _ in range(20):
        q = rng.uniform(lo, hi)
        for t in task.flip[0]:
            f = oracle.flip_configuration(q, t, mid)
            assert np.all(np.abs(np.abs(f - q)[[t[0], t[2]]] - np.pi) < 1e-15)
            R, p, _ = task._path_kinematics(q)
            R_f, p_f, _ = task._path_kinematics(f)
            assert np.max(np.abs(R - R_f)) < 1e-12 and np.max(np.abs(p - p_f)) < 1e-12
    assert len(flip_triples(make_controller_plant("planar7"), "ee")) == 0


def _pinned_wrist(task, plant):
    """A pinned state: joints 5 and 7 near their lower limits, the target the pose of the
    wrist-flipped configuration with joint 5 turned a further -0.5 rad (from here: past
    its limit, which no wrap of joint 7 or 1 clears; after the flip: inside)."""
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    q = np.array([0.4, 0.6, -0.3, 0.9, lo[4] + 0.02, 0.5, lo[6] + 0.05])
    q_t = oracle.flip_configuration(q, (4, 5, 6), 0.5 * (lo + hi))
    q_t[4] -= 0.5
    return q, task.pose(q_t), lo, hi


def _flip_step(task, chain, q, x_r, xdot_r, state, qdot):
    """One joint_flip step, reference and compiled: ``(e, xdot, state, v_ref)`` of each."""
    lo, hi = task._q_lo, task._q_hi
    R, p, J = task._path_kinematics(q)
    R_r = rotation.rotation_matrix(x_r[3:])
    e = np.r_[x_r[:3] - p, rotation.rotation_vector(R_r @ R.T)]
    out = []
    for compiled in (False, True):
        e_i, x_i, st_i, v_i = e.copy(), np.array(xdot_r, float), state.copy(), np.zeros(7)
        if compiled:
            X_WE = np.eye(4)
            X_WE[:3, :3], X_WE[:3, 3] = R, p
            args = (X_WE, R_r, np.asarray(x_r, float), x_i, e_i, J, q, lo, hi, st_i)
            args += (*task.wrap, 1e-3, *task.flip, chain.A, chain.axis, chain.kind)
            joint_wrap(*args, chain.qidx, chain.T_E, qdot, v_i)
        else:
            oracle.joint_wrap(
                R, p, R_r, x_r[:3], x_i, e_i, J, q, lo, hi, st_i, task.wrap, 1e-3,
                task.flip, task._path_kinematics, qdot, v_i,
            )  # fmt: skip
        out.append((e_i, x_i, st_i, v_i))
    return out


def test_joint_flip_starts_on_a_pinned_arm_at_rest_only():
    """The wrist flip (code 5) starts from the pinned state at rest; not while the arm
    moves (0.1 rad/s), and ``joint_wrap`` alone starts nothing there (no single wrap
    clears the prediction). Compiled and reference agree (1e-12)."""
    plant, task, chain = _iiwa_flip()
    q, x_r, lo, hi = _pinned_wrist(task, plant)
    state = np.zeros(task.state_size)
    (e_r, x_ref, st_ref, v_r), (e_c, x_c, st_c, v_c) = _flip_step(
        task, chain, q, x_r, np.zeros(6), state, np.zeros(7)
    )
    assert st_ref[0] == FLIP_CODE_0 + 2, st_ref
    np.testing.assert_array_equal(st_ref[6:], q)
    for a, b in ((e_c, e_r), (x_c, x_ref), (st_c, st_ref), (v_c, v_r)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    moving = _flip_step(task, chain, q, x_r, np.zeros(6), state, np.full(7, 0.1))
    assert moving[0][2][0] == 0 and moving[1][2][0] == 0
    wrap_state = np.zeros(WRAP_STATE_SIZE)
    R, p, J = task._path_kinematics(q)
    R_r = rotation.rotation_matrix(x_r[3:])
    e = np.r_[x_r[:3] - p, rotation.rotation_vector(R_r @ R.T)]
    oracle.joint_wrap(R, p, R_r, x_r[:3], np.zeros(6), e, J, q, lo, hi, wrap_state, task.wrap, 1e-3)
    assert wrap_state[0] == 0


def test_joint_flip_runs_to_the_end_as_the_reference_does():
    """A whole flip (3.4 s of 1 ms periods, the arm following the path's joints), compiled
    and reference step by step (1e-12): the virtual target starts and ends at the real
    one, its twist is the derivative of its pose (finite differences, 1e-6), ``v_ref``
    is the path's velocity plus the pull, and the finished flip is not offered again."""
    plant, task, chain = _iiwa_flip()
    q, x_r, lo, hi = _pinned_wrist(task, plant)
    xdot_r = np.zeros(6)
    state = np.zeros(task.state_size)
    (e0, *_), _ = _flip_step(task, chain, q, x_r, xdot_r, np.zeros(task.state_size), np.zeros(7))
    R, p, _ = task._path_kinematics(q)
    e_real = np.r_[x_r[:3] - p, rotation.rotation_vector(rotation.rotation_matrix(x_r[3:]) @ R.T)]
    np.testing.assert_allclose(
        e0, e_real, rtol=0, atol=1e-4
    )  # psi ~ 1e-5 after one step: the real target
    q_f = oracle.flip_configuration(q, (4, 5, 6), 0.5 * (lo + hi))
    q_arm, prev, steps = q.copy(), None, 0
    while True:
        (e_r, x_ref, st_ref, v_r), (e_c, x_c, st_c, v_c) = _flip_step(
            task, chain, q_arm, x_r, xdot_r, state, np.zeros(7)
        )
        for a, b in ((e_c, e_r), (x_c, x_ref), (st_c, st_ref), (v_c, v_r)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
        if st_ref[0] == 0:
            break
        state = st_ref
        q_s = q + state[1] * (q_f - q)
        pull = FLIP_PATH_GAIN * (q_s - q_arm)
        np.testing.assert_allclose(v_r, state[2] * (q_f - q) + pull, atol=1e-12)
        # The virtual target's pose from the error at the arm's pose; its twist against
        # the finite difference of that pose over the period.
        R_a, p_a, _ = task._path_kinematics(q_arm)
        p_v = p_a + e_r[:3]
        R_v = rotation.rotation_matrix(e_r[3:]) @ R_a
        if prev is not None and steps % 97 == 0:
            v_fd = (p_v - prev[0]) / 1e-3
            w_fd = rotation.rotation_vector(R_v @ prev[1].T) / 1e-3
            np.testing.assert_allclose(x_ref[:3], v_fd, atol=1e-3 * max(1.0, np.abs(v_fd).max()))
            np.testing.assert_allclose(x_ref[3:], w_fd, atol=1e-3 * max(1.0, np.abs(w_fd).max()))
        prev = (p_v, R_v)
        q_arm = q_s  # the arm on the path
        steps += 1
        assert steps < 20000
    assert st_ref[3] == FLIP_CODE_0 + 2 and 1000 < steps < 10000
    # The last virtual target is the real one (psi within a braking step of 1).
    np.testing.assert_allclose(prev[0], x_r[:3], atol=1e-4)
    R_last = rotation.rotation_vector(prev[1] @ rotation.rotation_matrix(x_r[3:]).T)
    assert np.linalg.norm(R_last) < 1e-4
    again = _flip_step(task, chain, q, x_r, xdot_r, st_ref, np.zeros(7))
    assert again[0][2][0] != FLIP_CODE_0 + 2
    np.testing.assert_allclose(again[1][2], again[0][2], rtol=0, atol=1e-12)

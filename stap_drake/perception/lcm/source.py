"""``perception: !Lcm {...}``: the planner's source, reading a perception process's estimates.

::

    LCM estimate channel --> estimates (LcmEstimateSource) --> target_pose, target_velocity,
    arm_positions ---------^ ^                                 obstacles, perception_status
    truth (scripted source) -+-> truth.target_pose, truth.target_velocity, truth.obstacles

Every ``poll_period_s`` the bus is looked at and the newest estimate record
(:mod:`.messages`) is kept. At any planner time ``t`` its age is ``t`` minus
the frame's scene time (the planner's clock at capture: the simulated world
stamps frames with the commands' time, a real camera must stamp them in the
controller's time base), and each item is **predicted forward by its age**
(at most ``max_predict_s``) on its filtered velocity:

- **target**: detected within ``target_hold_s`` of the frame's capture, ``p + v
  age`` with velocity ``v``; missed by the frames for longer, held where it was
  last estimated with zero velocity (the arm stops at it). The pipeline's
  latency is not a miss: counting it held a target detected in every frame
  wherever the latency was above ``target_hold_s``. Spatial: the attitude and
  angular velocity are the script's (the camera measures none), as in
  ``!Camera``. Before the first detection the target is the end effector's own
  pose.
- **obstacles**: ``p + v age`` with velocity ``v``; the radius the planner
  avoids is the estimate's (already grown by the tracker while missed) plus
  ``uncertainty_sigmas`` times its position uncertainty plus its speed times
  its age, that widening at most ``max_margin_growth_m``. An estimate older
  than ``max_predict_s`` (possible where ``stale_timeout_s`` is longer) is
  extrapolated no further but keeps its velocity, and its radius grows by its
  speed times the age not extrapolated, uncapped: the sphere it can have
  reached. (Reporting it at rest, frozen, let a loaded machine's 0.4-0.7 s
  old estimates lag a 0.1 m/s sphere into the arm.)
- **stale stream** (no estimate for ``stale_timeout_s``, e.g. the perception
  process died): the target becomes the end effector's pose at that moment
  (the arm holds where it is) and the obstacles are held, predicted no
  further, their margin widened by the full ``max_margin_growth_m``. Fresh
  estimates resume tracking.

``perception_status`` is ``[fresh and every item seen, target age, obstacle
ages]`` as for ``!Camera``; every output is finite. The truth (``truth.*``)
is the scenario's script on the planner's clock, for the run's metrics.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem

from stap_drake.perception.lcm.messages import (
    OBSTACLE_AXES,
    WALL_MODULUS_S,
    decode_estimate,
    drain,
    target_axes,
)
from stap_drake.perception.lcm.predict import (
    NEVER_S,
    POSE_GIVEN,
    POSE_MISSED,
    POSE_PREDICTED,
    RecordNumbers,
    predict_into,
    record_numbers,
)
from stap_drake.perception.scene import is_spatial
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.sources.scripted import make_scripted_source
from stap_drake.task import make_task

#: Where an obstacle is reported before any estimate (far above the arm), as ``!Camera``.
UNSEEN_OBSTACLE_P_W = np.array([0.0, 0.0, 10.0])


@dataclass
class EstimateState:
    """What the source remembers (the Context's abstract state).

    Every field is replaced, never changed in place: the newest record (a read-only
    mapping), tuples, and a read-only held pose. So a copy shares them, and Drake's
    copies of the state (two per poll, of the whole abstract value) cost the same at
    any point of a run. A deep copy of the record and of the growing age list took
    40-185 us each over a 20 s run at 30 frames/s, every 5 ms poll.
    """

    values: Mapping | None = None  # the newest record
    numbers: RecordNumbers | None = None  # its numbers (taken out once)
    capture_utime: int = 0  # its frame's scene time (us)
    age_at_receipt_s: float = 0.0
    t_receipt: float = 0.0
    received: int = 0
    rejected: int = 0
    target_seen: int = 0
    obstacles_seen: tuple = ()
    hold_pose: np.ndarray | None = None  # latched while stale (read-only)
    stale_time_s: float = 0.0
    ages: tuple = ()  # age at receipt of each record

    def __deepcopy__(self, memo):
        return copy.copy(self)


class LcmEstimateSource(LeafSystem):
    """The newest estimate on the bus, predicted to the planner's time.

    .. pydrake_system::

        name: estimates
        input_ports:
        - arm_positions
        - script_pose
        - script_velocity
        output_ports:
        - target_pose
        - target_velocity
        - obstacles
        - perception_status

    ``script_pose`` and ``script_velocity`` are the target's script (the scripted
    source's ``target_*``): a spatial target takes its attitude and angular velocity
    from them, as the camera measures none.

    Args:
        config: the ``Lcm`` perception config.
        target: the ``TargetSpec`` (its size; spatial or planar).
        obstacles: the ``ObstacleSpec`` list (names and radii).
        controller_plant: the arm alone (the end effector's pose).
        ee_frame: the end-effector frame.
        lcm: the bus, or None for a ``DrakeLcm`` on ``config.lcm_url``.
    """

    def __init__(self, config, target, obstacles, controller_plant, *, ee_frame, lcm=None):
        super().__init__()
        self._cfg = config
        self._spatial = is_spatial(target)
        self._names = [o.name for o in obstacles]
        self._radii = np.array([o.shape.radius_m for o in obstacles], dtype=float)
        self._n = len(obstacles)
        self._task = make_task(controller_plant, ee_frame)
        self._pose_size = 6 if self._spatial else 3
        # The record's names each output reads, and the rows of obstacles never seen.
        pos_names, vel_names = target_axes(self._spatial)
        self._target_keys = (
            tuple(f"target.{a}" for a in pos_names),
            tuple(f"target.{a}" for a in vel_names),
        )
        self._obstacle_keys = [
            (
                tuple(f"{o}.{a}" for a in OBSTACLE_AXES[0]),
                tuple(f"{o}.{a}" for a in OBSTACLE_AXES[1]),
                f"{o}.age_s",
                f"{o}.sigma_m",
                f"{o}.radius_m",
                f"{o}.seen",
            )
            for o in self._names
        ]
        # The outputs before any estimate, in one buffer: the pose (set from the arm) and
        # velocity 0, every obstacle unseen (far above the arm, its own radius), the
        # status [0, 1e6, 1e6...].
        size = self._pose_size
        self._status_at = 2 * size + OBSTACLE_STRIDE * self._n
        self._blank = np.zeros(self._status_at + 2 + self._n)
        unseen = self._blank[2 * size : self._status_at].reshape(self._n, OBSTACLE_STRIDE)
        unseen[:, :3] = UNSEEN_OBSTACLE_P_W
        unseen[:, 6] = self._radii
        self._blank[self._status_at + 1 :] = 1e6
        self._blank.setflags(write=False)
        # predict_into's arguments it does not read. Every argument keeps one type (the
        # given pose read-only, the script's ports writable as Eval gives them, the
        # numbers as record_numbers makes them, floats), so numba runs the one
        # specialization compiled here, on a record of zeros, never compiling in the loop.
        self._no_pose, self._no_script = np.zeros(size), np.zeros(size)
        self._no_pose.setflags(write=False)
        self._max_predict = float(config.max_predict_s)
        self._sigmas = float(config.uncertainty_sigmas)
        self._cap = float(config.max_margin_growth_m)
        self._lcm = DrakeLcm(config.lcm_url) if lcm is None else lcm
        self._latest: list[bytes] = []
        self._lcm.Subscribe(
            config.estimate_channel, lambda data: self._latest.__setitem__(slice(None), [data])
        )
        self._required = self._required_names()
        zeros = record_numbers(
            dict.fromkeys(self._required, 0.0), self._target_keys, self._obstacle_keys
        )
        self._predict(self._blank.copy(), POSE_GIVEN, self._no_pose, zeros, 0.0, 0.0, False)
        self._q = self.DeclareVectorInputPort("arm_positions", controller_plant.num_positions())
        self._script_pose = self.DeclareVectorInputPort("script_pose", self._pose_size)
        self._script_velocity = self.DeclareVectorInputPort("script_velocity", self._pose_size)
        self._state = self.DeclareAbstractState(
            AbstractValue.Make(EstimateState(obstacles_seen=(0,) * self._n))
        )
        deps = {self.time_ticket(), self.all_state_ticket(), self._q.ticket()}
        deps |= {self._script_pose.ticket(), self._script_velocity.ticket()}
        self._out = self.DeclareCacheEntry(
            description="predicted estimates",
            value_producer=self._producer(),
            prerequisites_of_calc=deps,
        )
        ticket = {self._out.ticket()}
        for name, size in (
            ("target_pose", self._pose_size),
            ("target_velocity", self._pose_size),
            ("obstacles", OBSTACLE_STRIDE * self._n),
            ("perception_status", 2 + self._n),
        ):
            self.DeclareVectorOutputPort(
                name, size, self._copier(name), prerequisites_of_calc=ticket
            )
        self.DeclareInitializationUnrestrictedUpdateEvent(self._first)
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.poll_period_s, 0.0, self._poll)

    def _producer(self):
        from pydrake.systems.framework import ValueProducer

        return ValueProducer(allocate=lambda: AbstractValue.Make(None), calc=self._calc)

    def _required_names(self) -> list[str]:
        """Every name the outputs read (a record without one is rejected)."""
        names = ["frame", "pipeline_s", "publish_wall_mod_s"]
        names += ["target.seen", "target.age_s", "target.sigma_m", *sum(self._target_keys, ())]
        for p_keys, u_keys, *scalars in self._obstacle_keys:
            names += [*p_keys, *u_keys, *scalars]
        return names

    # ---------------------------------------------------------------- state
    def estimate_state(self, context) -> EstimateState:
        """The source's state in ``context`` (this system's or the root's)."""
        return self.GetMyContextFromRoot(context).get_abstract_state(0).get_value()

    def frame_counts(self, context) -> dict:
        """Estimates received and items seen in them (for the summary)."""
        st = self.estimate_state(context)
        return {
            "frames": st.received,
            "target_detected": st.target_seen,
            "attitude_detected": 0,
            "obstacles_detected": list(st.obstacles_seen),
            "rejected": st.rejected,
            "estimate_age_at_receipt_s": list(st.ages),
            "stale_time_s": st.stale_time_s,
        }

    def _first(self, context, state):
        """Waits (wall clock) for the first estimate, so the run starts on one."""
        from stap_drake.hardware.lcm.status import HardwareError

        deadline = time.monotonic() + self._cfg.first_estimate_timeout_s
        st = self._copy(context)
        while st.values is None and time.monotonic() < deadline:
            self._lcm.HandleSubscriptions(20)
            self._take(st, context.get_time())
        if st.values is None:
            raise HardwareError(
                f"no estimate on {self._cfg.estimate_channel!r} ({self._cfg.lcm_url}) within "
                f"{self._cfg.first_estimate_timeout_s:g} s (is `stap-drake perceive` running? "
                f"{st.rejected} message(s) rejected)"
            )
        state.get_mutable_abstract_state(0).set_value(st)

    def _copy(self, context) -> EstimateState:
        return copy.copy(context.get_abstract_state(0).get_value())

    def _take(self, st: EstimateState, t: float) -> None:
        """Decodes the newest message, if any, into ``st``."""
        if not self._latest:
            return
        data = self._latest.pop()
        try:
            utime, values = decode_estimate(data)
            missing = [k for k in self._required if k not in values]
            if missing:
                raise ValueError(f"no {missing[0]!r} (another scenario's perception?)")
        except ValueError:
            st.rejected += 1
            return
        if st.values is not None and (utime, values["frame"]) <= (
            st.capture_utime,
            st.values["frame"],
        ):
            return  # not newer than what we have
        st.values, st.capture_utime = MappingProxyType(values), utime
        st.numbers = record_numbers(values, self._target_keys, self._obstacle_keys)
        transit = (time.time() - values["publish_wall_mod_s"]) % WALL_MODULUS_S
        st.age_at_receipt_s = values["pipeline_s"] + (
            transit if transit < 0.5 * WALL_MODULUS_S else 0.0
        )
        st.t_receipt = t
        st.received += 1
        st.ages = (*st.ages, st.age_at_receipt_s)
        st.target_seen += int(values["target.seen"] > 0.5)
        st.obstacles_seen = tuple(
            c + int(values[keys[-1]] > 0.5)
            for c, keys in zip(st.obstacles_seen, self._obstacle_keys, strict=True)
        )

    def _poll(self, context, state):
        st = self._copy(context)
        t = context.get_time()
        drain(self._lcm)
        self._take(st, t)
        # Stale: no new estimate for stale_timeout_s (the perception process died or
        # stalled). An estimate's own age (the pipeline's latency) is not staleness: it
        # is what the prediction and the widening of _calc are for.
        if self._silence(st, t) > self._cfg.stale_timeout_s:
            if st.hold_pose is None:  # hold where the arm is
                pose = np.array(self._task.pose(self._q.Eval(context)), dtype=float)
                pose.setflags(write=False)
                st.hold_pose = pose
            st.stale_time_s += self._cfg.poll_period_s
        else:
            st.hold_pose = None
        state.get_mutable_abstract_state(0).set_value(st)

    @staticmethod
    def _silence(st: EstimateState, t: float) -> float:
        """How long (planner time) the stream has given no new estimate at ``t``."""
        return t - st.t_receipt if st.values is not None else 1e6

    @staticmethod
    def _age(st: EstimateState, t: float) -> float:
        """Age of the newest estimate at planner time ``t``: since its frame's
        capture, in the planner's clock (the frame's scene time)."""
        return max(0.0, t - st.capture_utime * 1e-6) if st.values is not None else 1e6

    # ---------------------------------------------------------------- outputs
    def _calc(self, context, value):
        st = context.get_abstract_state(0).get_value()
        t, cfg, a = context.get_time(), self._cfg, st.numbers
        out = self._blank.copy()  # [pose, velocity, obstacle rows, status]
        if a is None:  # no estimate yet: the arm's own pose
            out[: self._pose_size] = self._task.pose(self._q.Eval(context))
            value.set_value(self._views(np.where(np.isfinite(out), out, 0.0)))
            return
        age = self._age(st, t)
        stale = st.hold_pose is not None
        predict = 0.0 if stale else min(age, self._max_predict)
        pose = self._no_pose
        if stale:
            mode, pose = POSE_GIVEN, st.hold_pose
        elif a.target_age >= NEVER_S:  # never seen: hold still where the arm is
            mode = POSE_GIVEN
            pose = np.array(self._task.pose(self._q.Eval(context)), dtype=float)
            pose.setflags(write=False)
        elif a.target_age > cfg.target_hold_s:  # missed: held, zero velocity
            mode = POSE_MISSED
        else:
            mode = POSE_PREDICTED
        if self._spatial and not stale and a.target_age < NEVER_S:  # the script's attitude
            script = (self._script_pose.Eval(context), self._script_velocity.Eval(context))
        else:
            script = None
        self._predict(out, mode, pose, a, predict, age, stale, script)
        value.set_value(self._views(out))

    def _predict(self, out, mode, pose, a: RecordNumbers, predict, age, stale, script=None):
        """:func:`predict_into` with the source's constants; ``script``: the script's
        ``(pose, velocity)`` for the attitude, or None."""
        has_script = script is not None
        script_pose, script_velocity = script if has_script else (self._no_script,) * 2
        predict_into(
            out, self._pose_size, mode, pose, a.p_t, a.v_t, predict, has_script, script_pose,
            script_velocity, a.P, a.U, a.speed, a.age, a.sigma, a.radius, a.seen, a.target_age,
            a.target_seen, age, stale, self._sigmas, self._cap,
        )  # fmt: skip

    def _views(self, out) -> dict:
        """The four outputs as views of the one buffer ``out`` (finite)."""
        size, at = self._pose_size, self._status_at
        return {
            "target_pose": out[:size],
            "target_velocity": out[size : 2 * size],
            "obstacles": out[2 * size : at],
            "perception_status": out[at:],
        }

    def _copier(self, name):
        def calc(context, output: BasicVector):
            output.SetFromVector(self._out.Eval(context)[name])

        return calc


class LcmPerception(Diagram):
    """The estimates from the bus with the scripted source's port names, and the truth.

    .. pydrake_system::

        name: perception
        input_ports:
        - arm_positions
        output_ports:
        - target_pose
        - target_velocity
        - obstacles
        - perception_status
        - truth.target_pose
        - truth.target_velocity
        - truth.obstacles
    """

    def __init__(self, config, target, obstacles, controller_plant, *, ee_frame, lcm=None):
        super().__init__()
        builder = DiagramBuilder()
        truth = builder.AddNamedSystem("truth", make_scripted_source(target, obstacles))
        est = builder.AddNamedSystem(
            "estimates",
            LcmEstimateSource(
                config, target, obstacles, controller_plant, ee_frame=ee_frame, lcm=lcm
            ),
        )
        builder.ExportInput(est.GetInputPort("arm_positions"), "arm_positions")
        builder.Connect(truth.GetOutputPort("target_pose"), est.GetInputPort("script_pose"))
        builder.Connect(truth.GetOutputPort("target_velocity"), est.GetInputPort("script_velocity"))
        for name in ("target_pose", "target_velocity", "obstacles", "perception_status"):
            builder.ExportOutput(est.GetOutputPort(name), name)
        for name in ("target_pose", "target_velocity", "obstacles"):
            builder.ExportOutput(truth.GetOutputPort(name), f"truth.{name}")
        builder.BuildInto(self)
        self.set_name("perception")
        self.estimates = est
        self.num_obstacles = len(obstacles)

    def frame_counts(self, root_context) -> dict:
        """Estimates received so far (see :meth:`LcmEstimateSource.frame_counts`)."""
        return self.estimates.frame_counts(root_context)

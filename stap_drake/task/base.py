"""The task-space interface: :class:`TaskSpace` and its period's :class:`TaskEval`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable


@dataclass(slots=True)
class TaskEval:
    """The task block of one planner period.

    Attributes:
        e: tracked rows of the pose error (N,), in m and rad.
        J: tracked rows of the task Jacobian (N, s), ``d x / d q``.
        xdot_r: tracked rows of the target's velocity (N,) (the feed-forward).
        S: length-unit scaling of the rows (N,): ``1 / task_length_unit_m``
            on position rows, 1 on attitude rows.
        e_pos: norm of the position error, m.
        e_att: norm of the attitude error, rad.
        v_ref: a joint velocity (s,) the task asks of the null space (rad/s; the
            spatial task's ``joint_flip`` path), or None.
    """

    e: np.ndarray
    J: np.ndarray
    xdot_r: np.ndarray
    S: np.ndarray
    e_pos: float
    e_att: float
    v_ref: np.ndarray | None = None


class TaskSpace:
    """What the planner tracks: pose coordinates, error, Jacobian rows, scaling.

    Subclasses set ``target_size`` (entries of ``target_pose`` and
    ``target_velocity``), ``position_size`` (how many of them are a position)
    and implement :meth:`pose`, :meth:`full_error` and :meth:`_rows_of`.

    Holds a scratch plant context (a workspace written before it is read).

    Args:
        plant: a finalized plant of the arm alone.
        ee_frame: name of the end-effector frame.
        track_attitude: track the attitude rows too (else position only).
        task_length_unit_m: the length unit of the position rows inside the
            planner's gains (1e-3: millimetres, in which the paper's gains
            behave as published).
    """

    name = "task"
    target_size = 0
    position_size = 0
    #: Entries of discrete state the task keeps between periods (the planner holds them
    #: in its Context and passes them to :meth:`evaluate`); 0: none.
    state_size = 0

    def __init__(
        self,
        plant: MultibodyPlant,
        ee_frame: str = "ee",
        *,
        track_attitude: bool = True,
        task_length_unit_m: float = 1e-3,
    ):
        self.plant = plant
        self._context = plant.CreateDefaultContext()
        self._frame_E = plant.GetFrameByName(ee_frame)
        self.frame_name = ee_frame
        self._world = plant.world_frame()
        self.track_attitude = bool(track_attitude)
        self.task_length_unit_m = float(task_length_unit_m)
        n = self.target_size
        self.rows = np.arange(n) if track_attitude else np.arange(self.position_size)
        scale = np.ones(n)
        scale[: self.position_size] = 1.0 / task_length_unit_m
        self.S = scale[self.rows]
        self._p_EoEo = np.zeros(3)
        self._jac_rows = np.asarray(self._rows_of(), dtype=int)

    @property
    def num_rows(self) -> int:
        """N, the number of tracked task rows."""
        return len(self.rows)

    # ------------------------------------------------------------ subclass API
    def _rows_of(self):
        """Rows of Drake's spatial Jacobian ``[w; v]`` giving the task's coordinates."""
        raise NotImplementedError

    def pose_from_transform(self, R, p) -> np.ndarray:
        """The task coordinates (``target_size``) of an end-effector pose."""
        raise NotImplementedError

    def full_error(self, x_r, x) -> np.ndarray:
        """The whole pose error (``target_size``) of pose ``x`` from target ``x_r``."""
        raise NotImplementedError

    def error_norms(self, e_full) -> tuple[float, float]:
        """``(|position error|, |attitude error|)`` of a full error, m and rad."""
        k = self.position_size
        return float(np.linalg.norm(e_full[:k])), float(np.linalg.norm(e_full[k:]))

    def row_scale(self, reach_m: float) -> np.ndarray:
        """Task units per unit-free unit of the tracked rows (N,): ``reach_m`` in
        the length unit on position rows, 1 on attitude rows (variable damping).

        Args:
            reach_m: the arm's characteristic length, m.
        """
        pos = self.rows < self.position_size
        return np.where(pos, reach_m / self.task_length_unit_m, 1.0)

    # ------------------------------------------------------------ shared
    def ee_position(self, q) -> np.ndarray:
        """Position ``p_WE`` of the end effector in the world frame, m."""
        return self._transform(q)[1].copy()

    def _transform(self, q):
        self.plant.SetPositions(self._context, q)
        X_WE = self._frame_E.CalcPoseInWorld(self._context)
        return X_WE.rotation().matrix(), X_WE.translation()

    def points_in_world(self, q, frame_names, p_FQ_list) -> np.ndarray:
        """World positions (rows, m) of points ``p_FQ`` fixed in the named frames, at ``q``."""
        self.plant.SetPositions(self._context, q)
        out = []
        for name, p_FQ in zip(frame_names, p_FQ_list, strict=True):
            X_WF = self.plant.GetFrameByName(name).CalcPoseInWorld(self._context)
            out.append(X_WF.multiply(np.asarray(p_FQ, dtype=float)))
        return np.array(out).reshape(-1, 3)

    def pose(self, q) -> np.ndarray:
        """End-effector pose in task coordinates (``target_size``)."""
        return self.pose_from_transform(*self._transform(q))

    def _kinematics(self, q):
        """``(R_WE, p_WE, J)`` with J the task-ordered Jacobian rows (target_size, s)."""
        R, p = self._transform(q)
        J6 = self.plant.CalcJacobianSpatialVelocity(
            self._context,
            JacobianWrtVariable.kQDot,
            self._frame_E,
            self._p_EoEo,
            self._world,
            self._world,
        )
        return R, p, J6[self._jac_rows]

    def pose_and_jacobian(self, q):
        """``(pose, J)``: pose (``target_size``) and its Jacobian rows (target_size, s)."""
        R, p, J = self._kinematics(q)
        return self.pose_from_transform(R, p), J

    def evaluate(self, q, x_r, xdot_r, state=None, qdot=None) -> TaskEval:
        """The task block of one period: error, Jacobian rows, feed-forward, scaling.

        Args:
            q: measured joint positions.
            x_r: target pose (``target_size``).
            xdot_r: target velocity (``target_size``); for the spatial task
                ``[v_WT; w_WT]``, the angular velocity (not the rate of the
                rotation vector).
            state: the task's discrete state (``state_size``), read and
                updated in place; None where ``state_size`` is 0.
            qdot: measured joint velocities (the spatial task's ``joint_flip`` starts
                only on an arm at rest), or None.

        Returns:
            A :class:`TaskEval`.
        """
        x, J = self.pose_and_jacobian(q)
        e_full = self.full_error(x_r, x)
        rows = self.rows
        e_pos, e_att = self.error_norms(e_full)
        return TaskEval(e_full[rows], J[rows], xdot_r[rows], self.S, e_pos, e_att)

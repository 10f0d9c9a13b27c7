"""The command side of the LCM adapter: the last guards before the bus."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem


class CommandGuard(LeafSystem):
    """The last guard before the bus: finite, in-limit, small-step commands.

    .. pydrake_system::

        name: command_guard
        input_ports:
        - position
        - velocity
        - position_measured
        - status_valid
        output_ports:
        - position_command
        - armed

    Sampled every ``period_s`` and at initialization. The guard arms on the
    first valid status, starting from the measured position. Once armed, each
    non-finite entry of ``position`` is replaced by the last good command, the
    command is clamped to ``max_jump_rad`` around the measured position and to
    ``[q_lower, q_upper]``; while the status is stale the last good command is
    held.
    ``armed`` is 0 until the first valid status (the gate after the sender
    then publishes an empty command). Non-finite ``position`` or ``velocity``
    inputs are counted (see :meth:`sanitized_commands`).

    Args:
        q_lower, q_upper: joint position limits (rad).
        period_s: bus period.
        max_jump_rad: largest distance of a command from the measured position.
    """

    def __init__(self, q_lower, q_upper, *, period_s: float, max_jump_rad: float):
        super().__init__()
        self.set_name("command_guard")
        self._lo = np.asarray(q_lower, dtype=float)
        self._hi = np.asarray(q_upper, dtype=float)
        self._jump = max_jump_rad
        s = self._lo.size
        self._position = self.DeclareVectorInputPort(name="position", size=s)
        self._velocity = self.DeclareVectorInputPort(name="velocity", size=s)
        self._measured = self.DeclareVectorInputPort(name="position_measured", size=s)
        self._status = self.DeclareVectorInputPort(name="status_valid", size=1)
        self._command = self.DeclareDiscreteState(s)
        # [armed, number of updates that saw a non-finite input]
        self._flags = self.DeclareDiscreteState(2)
        self.DeclareStateOutputPort("position_command", self._command)
        self.DeclareVectorOutputPort(name="armed", size=1, calc=self._calc_armed)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=period_s, offset_sec=0.0, update=self._update
        )
        # Arms already at initialization when the status gate was seeded.
        self.DeclareInitializationDiscreteUpdateEvent(update=self._update)

    def sanitized_commands(self, context) -> int:
        return int(context.get_discrete_state(self._flags).value()[1])

    def _calc_armed(self, context, output):
        output.SetAtIndex(0, context.get_discrete_state(self._flags).value()[0])

    def _update(self, context, discrete_state):
        valid = self._status.Eval(context)[0] > 0.5
        flags = context.get_discrete_state(self._flags).value().copy()
        last = context.get_discrete_state(self._command).value().copy()
        measured = self._measured.Eval(context)
        if flags[0] < 0.5:
            if not valid:
                return
            flags[0] = 1.0
            last = np.clip(measured, self._lo, self._hi)
        q = np.array(self._position.Eval(context), dtype=float)
        bad = ~np.isfinite(q)
        if bad.any() or not np.all(np.isfinite(self._velocity.Eval(context))):
            flags[1] += 1
        if valid:
            q[bad] = last[bad]
            q = np.clip(q, measured - self._jump, measured + self._jump)
            q = np.clip(q, self._lo, self._hi)
        else:
            q = last
        discrete_state.get_mutable_vector(self._command).SetFromVector(q)
        discrete_state.get_mutable_vector(self._flags).SetFromVector(flags)


class CommandGate(LeafSystem):
    """Passes the command message once armed, an empty one before.

    .. pydrake_system::

        name: command_gate
        input_ports:
        - lcmt_iiwa_command_in
        - armed
        output_ports:
        - lcmt_iiwa_command

    An empty ``lcmt_iiwa_command`` (``num_joints = 0``) is the conventional
    "nothing commanded yet" (it is what ``IiwaCommandReceiver`` starts with);
    a driver holds its position on it.

    Args:
        model_value: a C++ ``lcmt_iiwa_command`` value (the sender's output).
    """

    def __init__(self, model_value: AbstractValue):
        super().__init__()
        self.set_name("command_gate")
        self._empty = model_value.Clone()
        self._in = self.DeclareAbstractInputPort(
            name="lcmt_iiwa_command_in", model_value=model_value.Clone()
        )
        self._armed = self.DeclareVectorInputPort(name="armed", size=1)
        self.DeclareAbstractOutputPort(
            name="lcmt_iiwa_command", alloc=self._empty.Clone, calc=self._calc
        )

    def _calc(self, context, abstract_value):
        if self._armed.Eval(context)[0] > 0.5:
            abstract_value.SetFrom(self._in.EvalAbstract(context))
        else:
            abstract_value.SetFrom(self._empty)

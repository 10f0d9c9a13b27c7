"""The status side of the LCM adapter: decoding, checking and gating ``lcmt_iiwa_status``.

Drake's ``IiwaStatusReceiver`` outputs zeros before the first message, holds
the last message forever and aborts the process on a message whose joint
count differs. :class:`StatusGate` stands in front of it, and
:func:`wait_for_first_status` finds the message a run starts from.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
from drake import lcmt_iiwa_status
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcmInterface
from pydrake.systems.framework import LeafSystem

# _Serializer_[T] is the C++ serializer that LcmSubscriberSystem.Make(...,
# use_cpp_serializer=True) builds; the gate needs it to hand IiwaStatusReceiver
# a C++ lcmt_iiwa_status after checking the message in Python.
from pydrake.systems.lcm import SerializerInterface, _Serializer_

_log = logging.getLogger(__name__)

#: ``arm.status_age_s`` before the first valid status (finite, so logs stay finite).
NO_STATUS_AGE_S = 1.0e6

#: The array fields of ``lcmt_iiwa_status`` that ``IiwaStatusReceiver`` outputs.
STATUS_ARRAYS = (
    "joint_position_measured",
    "joint_velocity_estimated",
    "joint_position_commanded",
    "joint_position_ipo",
    "joint_torque_measured",
    "joint_torque_commanded",
    "joint_torque_external",
)


class HardwareError(RuntimeError):
    """The arm on the bus is missing or does not match the model."""


# ------------------------------------------------------------------ messages
class Undecodable:
    """Stands for bytes on the status channel that are not an ``lcmt_iiwa_status``."""

    def __init__(self, num_bytes: int, error: str):
        self.num_bytes = num_bytes
        self.error = error


class RawStatusSerializer(SerializerInterface):
    """Keeps the status channel's raw bytes; never raises.

    The subscriber calls ``Deserialize`` from inside the LCM handler, where an
    exception would take the process down, so nothing is decoded there: the
    gate decodes each new message once (:func:`decode_status`), and a foreign
    message becomes an :class:`Undecodable` that it rejects. Holding immutable
    ``bytes`` also keeps the subscriber's state cheap to copy: Drake copies the
    whole diagram state at every unrestricted update (1 kHz here), and a
    decoded message is a Python object that each copy would deep-copy.
    """

    def __init__(self):
        SerializerInterface.__init__(self)

    def CreateDefaultValue(self):
        return AbstractValue.Make(None)

    def Deserialize(self, buffer, abstract_value):
        abstract_value.set_value(bytes(buffer))

    def Serialize(self, abstract_value):
        return abstract_value.get_value()


def decode_status(data: bytes):
    """The ``lcmt_iiwa_status`` in ``data``, or an :class:`Undecodable`."""
    try:
        return lcmt_iiwa_status.decode(data)
    except Exception as e:  # noqa: BLE001 -- any decode failure is a rejected message
        return Undecodable(len(data), str(e))


def check_status(msg, num_joints: int, last_utime: float | None) -> str | None:
    """Why ``msg`` must not reach the planner, or None when it is valid.

    Args:
        msg: a decoded ``lcmt_iiwa_status`` (or an :class:`Undecodable`).
        num_joints: joints of the arm model.
        last_utime: time stamp of the last accepted message, or None.

    Returns:
        A one-line reason (``"num_joints=8, the arm has 7"``), or None.
    """
    if isinstance(msg, Undecodable):
        return f"undecodable message ({msg.num_bytes} bytes): {msg.error}"
    if not isinstance(msg, lcmt_iiwa_status):
        return f"unexpected message type {type(msg).__name__}"
    if msg.num_joints != num_joints:
        return f"num_joints={msg.num_joints}, the arm has {num_joints}"
    for name in STATUS_ARRAYS:
        values = getattr(msg, name)
        if len(values) != num_joints:
            return f"{name} has {len(values)} values, the arm has {num_joints} joints"
        if not all(math.isfinite(v) for v in values):
            return f"{name} is not finite"
    if last_utime is not None and msg.utime <= last_utime:
        return f"utime {msg.utime} does not advance past {int(last_utime)}"
    return None


def wait_for_first_status(
    lcm: DrakeLcmInterface, channel: str, num_joints: int, timeout_s: float
) -> lcmt_iiwa_status:
    """Blocks until a valid ``lcmt_iiwa_status`` arrives on ``channel``.

    Call it before the simulator initializes, with the ``DrakeLcm`` the
    hardware diagram uses: the message then also reaches the diagram's
    subscriber, so the planner starts from the measured position.

    Args:
        lcm: the LCM bus.
        channel: the status channel.
        num_joints: joints of the arm model.
        timeout_s: seconds (wall clock) to wait.

    Returns:
        The first valid status message.

    Raises:
        HardwareError: on timeout (naming the channel, URL and any rejected
            messages), or at once when a status has the wrong joint count.
    """
    # The subscription cannot be removed (pydrake returns no handle), so the
    # handler only keeps the latest bytes.
    latest: list[bytes] = []
    lcm.Subscribe(channel, lambda data: latest.__setitem__(slice(None), [data]))
    deadline = time.monotonic() + timeout_s
    rejected: list[str] = []
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        lcm.HandleSubscriptions(max(1, min(50, int(remaining * 1000))))
        if not latest:
            continue
        data = latest.pop()
        try:
            msg = lcmt_iiwa_status.decode(data)
        except Exception as e:  # noqa: BLE001
            rejected.append(f"undecodable message: {e}")
            continue
        if msg.num_joints != num_joints:
            raise HardwareError(
                f"status on {channel!r} has num_joints={msg.num_joints}, but the arm model "
                f"has {num_joints} joints: is the driver running the same URDF?"
            )
        reason = check_status(msg, num_joints, None)
        if reason is None:
            return msg
        rejected.append(reason)
    url = lcm.get_lcm_url() if hasattr(lcm, "get_lcm_url") else "?"
    detail = f"; rejected {len(rejected)}: {rejected[-1]}" if rejected else ""
    raise HardwareError(
        f"no valid lcmt_iiwa_status on channel {channel!r} ({url}) within {timeout_s:g} s"
        f"{detail}. Is the arm driver running (stap-drake arm-driver) on the same URL and "
        "channel, and does multicast reach this host (see docs/HARDWARE.md)?"
    )


# ------------------------------------------------------------------ status side
class StatusGate(LeafSystem):
    """Lets only valid status messages through; the watchdog of the bus.

    .. pydrake_system::

        name: status_gate
        input_ports:
        - lcmt_iiwa_status_raw
        output_ports:
        - lcmt_iiwa_status
        - status_valid
        - status_age_s

    Every ``poll_period_s`` the gate looks at the subscriber's latest message.
    A new message (different bytes) is accepted when :func:`check_status`
    finds nothing wrong; otherwise it is counted as rejected and the last
    accepted message stays on ``lcmt_iiwa_status`` (a C++ ``lcmt_iiwa_status``
    for ``IiwaStatusReceiver``; empty, i.e. zeros, before the first).
    ``status_age_s`` is the time since the last acceptance (``NO_STATUS_AGE_S``
    before it) and ``status_valid`` is 1 while that age is at most
    ``status_timeout_s``. After the status went stale, a sender whose time
    stamps restarted (a rebooted driver) is accepted again once two messages
    in a row advance.

    Args:
        num_joints: joints of the arm model.
        poll_period_s: how often the subscriber is looked at.
        status_timeout_s: age above which the status is stale.
    """

    # Layout of the discrete "watchdog" state.
    _HAS, _T_ACCEPT, _UTIME, _REJECTED, _ACCEPTED, _RESYNC_UTIME = range(6)

    def __init__(self, num_joints: int, *, poll_period_s: float, status_timeout_s: float):
        super().__init__()
        self.set_name("status_gate")
        self._s = num_joints
        self._timeout = status_timeout_s
        self._cpp = _Serializer_[lcmt_iiwa_status]()
        self._raw = self.DeclareAbstractInputPort(
            name="lcmt_iiwa_status_raw", model_value=AbstractValue.Make(None)
        )
        self._watchdog = self.DeclareDiscreteState(np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1.0]))
        # Encoded bytes of the last accepted message, of the last message looked
        # at, and the last reject reason.
        self._accepted_bytes = self.DeclareAbstractState(AbstractValue.Make(b""))
        self._seen_bytes = self.DeclareAbstractState(AbstractValue.Make(b""))
        self._reason = self.DeclareAbstractState(AbstractValue.Make(""))
        self.DeclareAbstractOutputPort(
            name="lcmt_iiwa_status",
            alloc=self._cpp.CreateDefaultValue,
            calc=self._calc_message,
            prerequisites_of_calc={self.abstract_state_ticket(self._accepted_bytes)},
        )
        self._valid = self.DeclareVectorOutputPort(
            name="status_valid", size=1, calc=self._calc_valid
        )
        self._age = self.DeclareVectorOutputPort(name="status_age_s", size=1, calc=self._calc_age)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            period_sec=poll_period_s, offset_sec=0.0, update=self._poll
        )

    # ------------------------------------------------------------ queries
    def rejected_messages(self, context) -> int:
        return int(context.get_discrete_state(self._watchdog).value()[self._REJECTED])

    def accepted_messages(self, context) -> int:
        return int(context.get_discrete_state(self._watchdog).value()[self._ACCEPTED])

    def last_reject_reason(self, context) -> str:
        return context.get_abstract_state(int(self._reason)).get_value()

    def num_joints(self) -> int:
        return self._s

    def seed(self, context, msg: lcmt_iiwa_status) -> None:
        """Accepts ``msg`` as if it had just arrived (call before the simulator starts).

        Seeding the gate with the message from :func:`wait_for_first_status`
        makes the measured state valid at initialization, so the planner seeds
        its plan from the real position and the first command is that position.

        Args:
            context: this system's context.
            msg: a valid status message.

        Raises:
            HardwareError: when ``msg`` is not valid.
        """
        reason = check_status(msg, self._s, None)
        if reason is not None:
            raise HardwareError(f"cannot start from this status: {reason}")
        data = msg.encode()
        w = np.array([1.0, context.get_time(), msg.utime, 0.0, 1.0, -1.0])
        context.SetDiscreteState(int(self._watchdog), w)
        context.get_mutable_abstract_state(int(self._accepted_bytes)).set_value(data)
        context.get_mutable_abstract_state(int(self._seen_bytes)).set_value(data)

    # ------------------------------------------------------------ events
    def _age_at(self, context, w) -> float:
        if w[self._HAS] < 0.5:
            return NO_STATUS_AGE_S
        return max(0.0, context.get_time() - w[self._T_ACCEPT])

    def _poll(self, context, state):
        data = self._raw.Eval(context)
        if data is None:
            return
        if data == context.get_abstract_state(int(self._seen_bytes)).get_value():
            return  # nothing new (or a duplicate of the last message)
        state.get_mutable_abstract_state(int(self._seen_bytes)).set_value(data)
        msg = decode_status(data)
        w = context.get_discrete_state(self._watchdog).value().copy()
        last = w[self._UTIME] if w[self._HAS] > 0.5 else None
        reason = check_status(msg, self._s, last)
        stale = self._age_at(context, w) > self._timeout
        if reason is not None and reason.startswith("utime") and stale:
            # A sender that restarted its clock: accept once two messages advance.
            if w[self._RESYNC_UTIME] >= 0 and msg.utime > w[self._RESYNC_UTIME]:
                reason = None
            else:
                w[self._RESYNC_UTIME] = msg.utime
        if reason is None:
            w[self._HAS] = 1.0
            w[self._T_ACCEPT] = context.get_time()
            w[self._UTIME] = msg.utime
            w[self._ACCEPTED] += 1
            w[self._RESYNC_UTIME] = -1.0
            state.get_mutable_abstract_state(int(self._accepted_bytes)).set_value(data)
        else:
            w[self._REJECTED] += 1
            kind = reason.split(" ", 1)[0]
            previous = context.get_abstract_state(int(self._reason)).get_value()
            if previous.split(" ", 1)[0] != kind:
                _log.warning("status rejected (t=%.3f s): %s", context.get_time(), reason)
            state.get_mutable_abstract_state(int(self._reason)).set_value(reason)
        state.get_mutable_discrete_state(self._watchdog).set_value(w)

    # ------------------------------------------------------------ outputs
    def _calc_message(self, context, abstract_value):
        data = context.get_abstract_state(int(self._accepted_bytes)).get_value()
        if data:
            self._cpp.Deserialize(data, abstract_value)
        else:
            abstract_value.SetFrom(self._cpp.CreateDefaultValue())

    def _calc_age(self, context, output):
        w = context.get_discrete_state().get_value(self._watchdog)
        output.SetAtIndex(0, self._age_at(context, w))

    def _calc_valid(self, context, output):
        w = context.get_discrete_state().get_value(self._watchdog)
        fresh = w[self._HAS] > 0.5 and self._age_at(context, w) <= self._timeout
        output.SetAtIndex(0, 1.0 if fresh else 0.0)

"""The hardware seam: one factory, simulated arm or real arm, same ports.

Exported ports of the returned ``hardware_interface`` diagram (s joints):

- inputs ``arm.position`` (s), ``arm.velocity`` (s): planned commands;
- outputs ``arm.position_measured`` (s), ``arm.velocity_measured`` (s),
  ``arm.state_estimated`` (2s), ``arm.status_valid`` (1),
  ``arm.status_age_s`` (1).

The simulated backend is a discrete MultibodyPlant whose joint actuators are
PD servos on ``[q_d; qdot_d]`` (as a commercial position/velocity joint driver
is), sampled by a zero-order hold at the bus period.
"""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JointActuatorIndex, PdControllerGains
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    Demultiplexer,
    Multiplexer,
    ZeroOrderHold,
)

from stap_drake.hardware.config import LcmHardware, SimHardware
from stap_drake.models import add_arm, servo_gains

PORT_NAMES_IN = ("arm.position", "arm.velocity")
PORT_NAMES_OUT = (
    "arm.position_measured",
    "arm.velocity_measured",
    "arm.state_estimated",
    "arm.status_valid",
    "arm.status_age_s",
)


def make_controller_plant(model: str = "planar7") -> MultibodyPlant:
    """A finalized plant of the arm alone, for the planner's kinematics."""
    plant = MultibodyPlant(0.0)
    add_arm(plant, model)
    plant.Finalize()
    return plant


def add_missing_actuators(plant: MultibodyPlant, instance) -> int:
    """Gives each revolute/prismatic joint of ``instance`` an actuator if it has none.

    A URDF exported from CAD has no ``<transmission>`` tags, so Drake adds no
    actuators and the simulated drivers would have nothing to servo. A model
    that declares any actuator is left as it is (the shipped arms declare all).

    Args:
        plant: an unfinalized plant holding the arm.
        instance: the arm's model instance.

    Returns:
        The number of actuators added.
    """
    for i in range(plant.num_actuators()):
        if plant.get_joint_actuator(JointActuatorIndex(i)).model_instance() == instance:
            return 0
    added = 0
    for j in plant.GetJointIndices(instance):
        joint = plant.get_joint(j)
        if joint.type_name() in ("revolute", "prismatic") and joint.num_velocities() == 1:
            plant.AddJointActuator(f"{joint.name()}_actuator", joint)
            added += 1
    return added


def make_driven_plant(
    model: str, time_step_s: float, kp: float, kd: float, *, sampled_output_ports: bool = False
):
    """A finalized discrete plant of the arm whose joint actuators are PD servos.

    The arm moves without gravity (the planar arm lies in the horizontal plane;
    a spatial arm's drivers compensate it), as the real arm's joint drivers
    present it to the planner. Both simulated arms use it: the in-diagram
    :class:`SimHardwareInterface` (computed ports, below) and the ``arm-driver``
    process (sampled ports: its status reports each step's torque, which a
    computed port would get by solving SAP a second time).

    The plant's output ports are computed from its state when evaluated, not
    sampled at each step (``SetUseSampledOutputPorts(False)``): the drivers' step
    is the same (the state output is the state either way;
    see below), and the
    step no longer stores contact results and reaction forces that nothing
    reads: about 13 % of the SAP step on planar7 (``benchmarks/``).
    (``tests/test_sim_plant.py`` checks a commanded motion bit for bit.)

    Args:
        model: the arm (see :func:`stap_drake.models.add_arm`).
        time_step_s: the plant's discrete step (s).
        kp: driver stiffness (N m/rad); kd: driver damping (N m s/rad): one value for
            every joint, or one per joint in velocity order (:func:`servo_gains`).
        sampled_output_ports: Drake's default (True) stores the outputs at each
            step; kept for the test that shows the choice changes nothing.

    Returns:
        ``(plant, instance)``.
    """
    plant = MultibodyPlant(time_step_s)
    plant.SetUseSampledOutputPorts(sampled_output_ports)
    instance = add_arm(plant, model)
    add_missing_actuators(plant, instance)
    plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
    kp, kd = np.asarray(kp, dtype=float), np.asarray(kd, dtype=float)
    # Per-joint gains are in velocity order, which is known once a plant is finalized:
    # the controller plant's, by joint name.
    order = None
    if kp.ndim or kd.ndim:
        arm = make_controller_plant(model)
        joints = arm.GetJointIndices(
            arm.GetModelInstanceByName(plant.GetModelInstanceName(instance))
        )
        order = {arm.get_joint(j).name(): arm.get_joint(j).velocity_start() for j in joints}
    for i in range(plant.num_actuators()):
        actuator = plant.get_mutable_joint_actuator(JointActuatorIndex(i))
        j = order[actuator.joint().name()] if order is not None else 0
        p_j = float(kp[j]) if kp.ndim else float(kp)
        d_j = float(kd[j]) if kd.ndim else float(kd)
        actuator.set_controller_gains(PdControllerGains(p=p_j, d=d_j))
    plant.Finalize()
    return plant, instance


def make_hardware_interface(
    config: SimHardware | LcmHardware,
    model: str,
    controller_plant: MultibodyPlant,
    *,
    lcm=None,
):
    """Builds the robot side of the diagram for one hardware config.

    Args:
        config: the scenario's ``hardware`` (not modified).
        model: the arm model (see :func:`stap_drake.models.add_arm`), simulated
            by the ``SimHardware`` backend.
        controller_plant: plant of the arm alone (joint count and limits).
        lcm: an existing ``DrakeLcm`` for the LCM backend, or None.

    Returns:
        A ``Diagram`` named ``hardware_interface`` with the ports listed in
        this module's docstring.
    """
    if isinstance(config, SimHardware):
        return SimHardwareInterface(model, config)
    if isinstance(config, LcmHardware):
        from stap_drake.hardware.lcm.factory import make_lcm_hardware_interface

        return make_lcm_hardware_interface(config, controller_plant, lcm=lcm)
    raise TypeError(f"hardware: unknown backend {type(config).__name__}")


class SimHardwareInterface(Diagram):
    """Simulated arm: a discrete MultibodyPlant with PD joint drivers.

    .. pydrake_system::

        name: hardware_interface
        input_ports:
        - arm.position
        - arm.velocity
        output_ports:
        - arm.position_measured
        - arm.velocity_measured
        - arm.state_estimated
        - arm.status_valid
        - arm.status_age_s
    """

    def __init__(self, model: str, config: SimHardware):
        super().__init__()
        builder = DiagramBuilder()
        kp, kd = servo_gains(model)
        kp = kp if config.kp is None else config.kp
        kd = kd if config.kd is None else config.kd
        plant, instance = make_driven_plant(model, config.plant_time_step_s, kp, kd)
        builder.AddNamedSystem("plant", plant)
        s = plant.num_positions(instance)
        mux = builder.AddNamedSystem("desired_state", Multiplexer([s, s]))
        builder.Connect(mux.get_output_port(), plant.get_desired_state_input_port(instance))
        builder.ExportInput(mux.get_input_port(0), "arm.position")
        builder.ExportInput(mux.get_input_port(1), "arm.velocity")
        zoh = builder.AddNamedSystem("bus_sampler", ZeroOrderHold(config.bus_period_s, 2 * s))
        builder.Connect(plant.get_state_output_port(instance), zoh.get_input_port())
        demux = builder.AddNamedSystem("state_split", Demultiplexer([s, s]))
        builder.Connect(zoh.get_output_port(), demux.get_input_port())
        builder.ExportOutput(demux.get_output_port(0), "arm.position_measured")
        builder.ExportOutput(demux.get_output_port(1), "arm.velocity_measured")
        builder.ExportOutput(zoh.get_output_port(), "arm.state_estimated")
        ok = builder.AddNamedSystem("status_valid", ConstantVectorSource([1.0]))
        age = builder.AddNamedSystem("status_age", ConstantVectorSource([0.0]))
        builder.ExportOutput(ok.get_output_port(), "arm.status_valid")
        builder.ExportOutput(age.get_output_port(), "arm.status_age_s")
        builder.BuildInto(self)
        self.set_name("hardware_interface")
        self.plant = plant
        self.instance = instance
        self._zoh = zoh

    def set_initial_positions(self, context, q0) -> None:
        """Puts the simulated arm at rest at ``q0`` (and the bus sample with it)."""
        q0 = np.asarray(q0, dtype=float)
        plant_context = self.plant.GetMyMutableContextFromRoot(context)
        self.plant.SetPositions(plant_context, self.instance, q0)
        self.plant.SetVelocities(plant_context, self.instance, np.zeros_like(q0))
        zoh_context = self._zoh.GetMyMutableContextFromRoot(context)
        self._zoh.SetVectorState(zoh_context, np.concatenate([q0, np.zeros_like(q0)]))

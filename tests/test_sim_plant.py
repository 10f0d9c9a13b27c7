"""The simulated arm's plant: computed output ports step exactly as sampled ones.

``make_driven_plant`` turns off Drake's sampled output ports (they store contact
results and reaction forces at each step, which nothing here reads; about 13 %
of the SAP step on planar7). The joint drivers must behave exactly as before.
"""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from stap_drake.hardware.sim import make_driven_plant
from stap_drake.models import servo_gains


def _replay(model: str, sampled: bool, seconds: float = 0.4) -> np.ndarray:
    """Joint states every 1 ms while the desired state follows a 2 Hz sine."""
    kp, kd = servo_gains(model)
    plant, instance = make_driven_plant(model, 0.001, kp, kd, sampled_output_ports=sampled)
    assert plant.has_sampled_output_ports() == sampled
    simulator = Simulator(plant)
    context = simulator.get_mutable_context()
    s = plant.num_positions()
    port = plant.get_desired_state_input_port(instance)
    amplitude = 0.3 * np.linspace(0.5, 1.0, s)
    states = []
    for k in range(1, int(round(seconds / 0.001)) + 1):
        t = 0.001 * k
        w = 2 * np.pi * 2.0
        port.FixValue(context, np.r_[amplitude * np.sin(w * t), amplitude * w * np.cos(w * t)])
        simulator.AdvanceTo(t)
        states.append(plant.get_state_output_port(instance).Eval(context).copy())
    return np.array(states)


@pytest.mark.parametrize("model", ["planar7", "iiwa14"])
def test_computed_output_ports_step_the_drivers_bit_for_bit(model):
    sampled = _replay(model, sampled=True)
    computed = _replay(model, sampled=False)
    # The arm really moved (the comparison is not between two arms at rest).
    assert np.ptp(sampled[:, 0]) > 0.1
    # Tolerance 0: the same SAP problem is solved from the same state; only what
    # the plant stores for its outputs differs.
    np.testing.assert_array_equal(computed, sampled)

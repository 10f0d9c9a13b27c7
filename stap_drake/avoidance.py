"""Obstacle avoidance (eq. 3): placeholder until clearance queries land."""


def make_avoidance(scenario, controller_plant):
    """Returns the avoidance term for the scenario's obstacles, or None."""
    return None

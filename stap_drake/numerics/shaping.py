"""Limit shaping, compiled: the planned acceleration a joint may take and stay in its limits."""

from __future__ import annotations

import math

from stap_drake.numerics.jit import njit
from stap_drake.numerics.laws import BRAKE_FRACTION, LIMIT_MARGIN


@njit(cache=True)
def _upper_acceleration(d, v, v_max, a_max, tau, period):
    """Mirror of :func:`stap_drake.laws._upper_acceleration` (one joint)."""
    ad = BRAKE_FRACTION * a_max * period
    v_brake = math.sqrt(ad * ad + 2.0 * BRAKE_FRACTION * a_max * d) - ad
    gap = min(v_max - LIMIT_MARGIN, v_brake) - v
    a = gap / max(tau, period) if gap >= 0.0 else gap / period
    return min(a, a_max)

"""Longitudinal double-integrator vehicle model (paper eq. ``vehicle_model``).

State ``x = [s, v]``: path length along the route [m] and speed [m/s]; input ``u``:
acceleration [m/s^2]. The discretisation is the exact one for a piecewise-constant
acceleration, which is SUMO's ballistic update (``--step-method.ballistic``):

    v+ = v + u dt,        s+ = s + (v + v+) / 2 * dt

Because it is exact for constant ``u``, ``k`` steps of ``dt`` with the same ``u`` equal one
step of ``k * dt``: the planner can use a coarser step than SUMO and still predict SUMO
exactly (tested in ``tests/test_step_equivalence.py``).
"""

from __future__ import annotations

from .sym import Scalar, fmax


def step(s_m: Scalar, v_mps: Scalar, u_mps2: Scalar, dt_s: float) -> tuple[Scalar, Scalar]:
    """One ballistic step.

    Args:
        s_m: path length [m].
        v_mps: speed [m/s].
        u_mps2: acceleration held over the step [m/s^2].
        dt_s: step length [s].

    Returns:
        ``(s_next [m], v_next [m/s])``.
    """
    v_next = v_mps + u_mps2 * dt_s
    s_next = s_m + 0.5 * (v_mps + v_next) * dt_s
    return s_next, v_next


def no_reverse(v_mps: Scalar, u_mps2: Scalar, dt_s: float) -> Scalar:
    """Limit a deceleration so the speed does not go below zero within one step.

    SUMO never drives backwards; clipping the input this way keeps the model and SUMO
    identical when a vehicle comes to a stop.

    Args:
        v_mps: speed [m/s].
        u_mps2: requested acceleration [m/s^2].
        dt_s: step length [s].

    Returns:
        ``max(u, -v / dt)`` [m/s^2].
    """
    return fmax(u_mps2, -v_mps / dt_s)

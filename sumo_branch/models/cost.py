"""Stage cost shared by the MPC objective and the closed-loop evaluation.

``l(v, u, u_prev) = q_v (v - v_ref)^2 + r_u u^2 + r_j ((u - u_prev) / dt)^2`` [per s];
the cost of a trajectory is ``sum_k l_k dt`` so it does not depend on the step length.
"Closed-loop cost" in studies is this sum over the executed trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass

from .sym import Scalar


@dataclass(frozen=True)
class CostWeights:
    """Weights of the stage cost.

    Attributes:
        q_v: speed tracking weight [1/(m/s)^2].
        r_u: acceleration weight [1/(m/s^2)^2].
        r_j: jerk weight [1/(m/s^3)^2].
    """

    q_v: float = 1.0
    r_u: float = 1.0
    r_j: float = 0.5


def stage_cost(
    v_mps: Scalar,
    u_mps2: Scalar,
    u_prev_mps2: Scalar,
    v_ref_mps: Scalar,
    weights: CostWeights,
    dt_s: float,
) -> Scalar:
    """Stage cost times the step length, ``l(v, u, u_prev) * dt`` [-]."""
    jerk = (u_mps2 - u_prev_mps2) / dt_s
    return dt_s * (
        weights.q_v * (v_mps - v_ref_mps) ** 2 + weights.r_u * u_mps2**2 + weights.r_j * jerk**2
    )

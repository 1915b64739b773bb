"""Human decision model at the intersection (paper eq. ``crossing_frequency``).

After Marti et al. (2015): the probability that the HV crosses ahead of the AV,

    P_cross = w / (1 + exp(-a CT_cross)) + (1 - w) / (1 + exp(-b CT_stop)),

with two "critical times" [s]:

- ``CT_cross``: the HV's time margin for crossing ahead of the AV — the AV's time to reach
  the conflict zone, ``d_o / v_o`` (``v_o`` smoothed as ``sqrt(v_o^2 + eps^2)`` so it
  stays finite and differentiable as the AV stops), minus the HV's minimum time to clear
  the zone accelerating at ``A_max`` up to its speed limit;
- ``CT_stop``: the time left before the HV must start braking at ``D_max`` to stop before
  the zone, ``(d - v^2 / (2 D_max)) / v`` (``v`` smoothed the same way).

**Assumption.** Marti et al.'s fitted ``a``, ``b`` and ``w`` are not in the paper. The
defaults below are our choice (documented in the README) and are scenario parameters:
``a > 0`` (more margin to cross -> crossing more likely) and ``b < 0`` (less time left
to stop comfortably -> crossing more likely, since stopping is no longer an option).

All functions take floats or CasADi symbols, so the MPC differentiates ``P_cross`` with
respect to the AV's state at the branching time.
"""

from __future__ import annotations

from dataclasses import dataclass

from .sym import Scalar, fmax, fmin, if_else, sigmoid, smooth_positive, sqrt

_SQRT_EPS = 1e-10  # [m^2/s^2]


@dataclass(frozen=True)
class DecisionParams:
    """Parameters of the crossing-probability model.

    Attributes:
        a_per_s: slope of the crossing affordance ``a`` [1/s].
        b_per_s: slope of the stopping affordance ``b`` [1/s].
        w: weight of the crossing affordance, in ``[0, 1]``.
        accel_max_mps2: HV acceleration used to clear the zone ``A_max`` [m/s^2].
        decel_max_mps2: HV braking used to stop before the zone ``D_max`` [m/s^2].
        v_limit_mps: HV speed limit while clearing the zone [m/s].
        v_eps_mps: speed smoothing ``eps`` [m/s].
    """

    a_per_s: float = 1.0
    b_per_s: float = -1.0
    w: float = 0.7
    accel_max_mps2: float = 2.0
    decel_max_mps2: float = 4.0
    v_limit_mps: float = 15.0
    v_eps_mps: float = 0.5


def time_to_cover(
    distance_m: Scalar, v_mps: Scalar, accel_mps2: float, v_limit_mps: float
) -> Scalar:
    """Minimum time to cover a distance accelerating at ``accel`` up to ``v_limit`` [s].

    Args:
        distance_m: distance to cover [m] (>= 0; negative counts as 0).
        v_mps: current speed [m/s] (speeds above the limit count as the limit).
        accel_mps2: acceleration [m/s^2] (> 0).
        v_limit_mps: speed limit [m/s] (> 0).
    """
    d = fmax(distance_m, 0.0)
    v = fmin(fmax(v_mps, 0.0), v_limit_mps)
    d_accel = (v_limit_mps * v_limit_mps - v * v) / (2.0 * accel_mps2)
    # The tiny constant keeps the derivative finite at v = d = 0 (CasADi evaluates both
    # sides of the if_else); it changes the time by < 1e-5 s.
    t_accelerating = (sqrt(v * v + 2.0 * accel_mps2 * d + _SQRT_EPS) - v) / accel_mps2
    t_to_limit = (v_limit_mps - v) / accel_mps2 + (d - d_accel) / v_limit_mps
    return if_else(d <= d_accel, t_accelerating, t_to_limit)


def ct_cross(
    av_to_zone_m: Scalar,
    v_av_mps: Scalar,
    hv_to_clear_m: Scalar,
    v_hv_mps: Scalar,
    params: DecisionParams,
) -> Scalar:
    """Critical time to cross ``CT_cross`` [s].

    Args:
        av_to_zone_m: distance of the AV's front to the start of the conflict zone ``d_o`` [m].
        v_av_mps: AV speed ``v_o`` [m/s].
        hv_to_clear_m: distance the HV's front must travel until its rear has left the
            zone (to the zone end plus its length) [m].
        v_hv_mps: HV speed [m/s].
        params: model parameters.
    """
    t_av = av_to_zone_m / smooth_positive(v_av_mps, params.v_eps_mps)
    t_hv = time_to_cover(hv_to_clear_m, v_hv_mps, params.accel_max_mps2, params.v_limit_mps)
    return t_av - t_hv


def ct_stop(hv_to_zone_m: Scalar, v_hv_mps: Scalar, params: DecisionParams) -> Scalar:
    """Critical time to stop ``CT_stop`` [s].

    Args:
        hv_to_zone_m: distance of the HV's front to the start of the conflict zone ``d`` [m].
        v_hv_mps: HV speed ``v`` [m/s].
        params: model parameters.
    """
    braking_m = v_hv_mps * v_hv_mps / (2.0 * params.decel_max_mps2)
    return (hv_to_zone_m - braking_m) / smooth_positive(v_hv_mps, params.v_eps_mps)


def p_cross_from_times(ct_cross_s: Scalar, ct_stop_s: Scalar, params: DecisionParams) -> Scalar:
    """Paper eq. ``crossing_frequency`` on given critical times."""
    return params.w * sigmoid(params.a_per_s * ct_cross_s) + (1.0 - params.w) * sigmoid(
        params.b_per_s * ct_stop_s
    )


def p_cross(
    av_to_zone_m: Scalar,
    v_av_mps: Scalar,
    hv_to_zone_m: Scalar,
    hv_to_clear_m: Scalar,
    v_hv_mps: Scalar,
    params: DecisionParams,
) -> Scalar:
    """Probability that the HV crosses ahead of the AV, in ``[0, 1]``.

    Args:
        av_to_zone_m: AV front to zone start [m].
        v_av_mps: AV speed [m/s].
        hv_to_zone_m: HV front to zone start [m].
        hv_to_clear_m: HV front distance until its rear has left the zone [m].
        v_hv_mps: HV speed [m/s].
        params: model parameters.
    """
    return p_cross_from_times(
        ct_cross(av_to_zone_m, v_av_mps, hv_to_clear_m, v_hv_mps, params),
        ct_stop(hv_to_zone_m, v_hv_mps, params),
        params,
    )


def p_cross_at(
    xi_a_m: Scalar,
    v_a_mps: Scalar,
    xi_h_m: Scalar,
    v_h_mps: Scalar,
    human_zone_m: float,
    human_length_m: float,
    params: DecisionParams,
) -> Scalar:
    """:func:`p_cross` of the vehicles' positions relative to their conflict zones.

    The one mapping of states to the model's distances, used by the simulated HV, the
    planner's NLP and the benchmark's reference alike.

    Args:
        xi_a_m: AV front relative to its zone's start, ``s - s_conflict`` [m].
        v_a_mps: AV speed [m/s].
        xi_h_m: HV front relative to its zone's start [m].
        v_h_mps: HV speed [m/s].
        human_zone_m: the zone's length along the HV's route ``Z_H`` [m].
        human_length_m: HV length ``L_H`` [m].
        params: model parameters.
    """
    to_clear_m = human_zone_m + human_length_m - xi_h_m
    return p_cross(-xi_a_m, v_a_mps, -xi_h_m, to_clear_m, v_h_mps, params)

"""Human-driver policies (paper section "Human driving policies").

Every policy is a pure function of floats or CasADi symbols, used by the SUMO simulator
to drive the human vehicle (HV) *and* by the MPC to predict it. Positions are
``xi = s - s_conflict`` [m], the path length relative to each vehicle's own conflict point,
so the AV and the HV share one coordinate along the merged lane.

Policies:

- velocity tracking (eq. ``policy_velocity_tracking``): ``u = K_v (v_ref - v)``;
- vehicle following (eq. ``policy_velocity_following``), when the AV is ahead
  (:func:`av_leads`, ``xi_A >= xi_H``: the one leader rule of the simulator and the
  prediction, paper: "the HV follows the AV if it is ahead"): the paper
  writes it as a case split on ``v < v_ref``; we use its continuous reading
  ``u = min(K_v (v_ref - v), K_v (v_lead - v) + K_d (d - d_ref))`` — the HV tracks its
  reference but never accelerates harder than the gap to the vehicle ahead allows. It is
  identical to the paper whenever the gap term is the binding one and keeps the NLP free
  of a discontinuity in ``v``;
- stop: constant deceleration that brings the HV to rest at a stop position before the
  conflict zone, ``u = -v^2 / (2 (xi_stop - xi))``.

Several HVs on one lane (:func:`policy_acceleration`'s ``hv_ahead``): every policy, before
and after ``s_br``, also keeps its distance to the HV directly ahead on its lane with the
same vehicle-following law, ``u = min(u_policy, K_v (v_ahead - v) + K_d (d - d_ref))`` —
blind to the AV before branching as in the paper, never blind to the car in front. With
the AV also ahead (``follow`` after branching), the HV respects both: the smaller of the
two laws' accelerations. Behind another HV the law alone is not collision-free: a
leader braking at a constant ``a`` leaves the follower, in steady state, ``|a| / K_d``
short of ``d_ref`` (7.6 m at the stop policy's typical 1.5 m/s^2, 20 m at the 4 m/s^2
limit), so HVs queueing to a stop line or braking for a vehicle cutting in ran into
each other. So behind an HV the acceleration is also capped by :func:`safe_following`
(the stopping-distance condition of Gipps' and SUMO's Krauss model): after the step the
HV can still stop ``safe_distance_m`` (front to front) behind the point where the HV
ahead would stop braking at the follower's own limit. The cap binds only when closing in
(in steady following at ``d_ref`` it does not); the AV-following law stays the paper's.

Every output is bounded to ``[-brake_limit, accel_max]``: the courtesy braking limit of
the paper ("assumes a limit to the HV's braking capabilities") applies to the HV in the
simulator and in the prediction alike. ``no_reverse`` keeps the speed non-negative.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any

from .sym import Scalar, clip, fmax, fmin, if_else, is_symbolic, sqrt
from .vehicle import no_reverse


class PolicyKind(str, Enum):
    """How a human policy computes its acceleration."""

    TRACK = "track"
    """Velocity tracking; ignores the AV (the non-interactive model)."""
    FOLLOW = "follow"
    """Velocity tracking, vehicle following when the AV is ahead (interaction-aware)."""
    STOP = "stop"
    """Stop before the conflict zone."""


@dataclass(frozen=True)
class DriverParams:
    """Gains and limits shared by all policies of one human driver.

    Attributes:
        k_v: velocity gain ``K_v`` [1/s].
        k_d: distance gain ``K_d`` [1/s^2].
        d_ref_m: desired front-to-front distance to the vehicle ahead ``d_ref`` [m].
        accel_max_mps2: largest acceleration the driver applies [m/s^2].
        brake_limit_mps2: courtesy braking limit, the largest deceleration [m/s^2] (> 0).
        safe_distance_m: front-to-front distance [m] behind the stopping point of the HV
            ahead that :func:`safe_following` keeps (its length and a standstill gap:
            5 m + 2 m).
    """

    k_v: float = 0.6
    k_d: float = 0.2
    d_ref_m: float = 12.0
    accel_max_mps2: float = 2.5
    brake_limit_mps2: float = 4.0
    safe_distance_m: float = 7.0


@dataclass(frozen=True)
class HumanPolicy:
    """One human policy ``pi^j``: a kind and its reference.

    Attributes:
        name: branch name shown in plans and tables (``fast``, ``keep``, ``cross`` ...).
        kind: how the acceleration is computed.
        v_ref_mps: reference speed [m/s] (``track`` and ``follow``).
        xi_stop_m: stop position relative to the conflict point [m] (``stop``; < 0).
        standstill_m: ``stop``: the floor of the distance left in :func:`stopping` [m]
            (the smaller, the less the HV creeps past its line once stopped).
    """

    name: str
    kind: PolicyKind
    v_ref_mps: float = 0.0
    xi_stop_m: float = 0.0
    standstill_m: float = 0.5


def av_leads(xi_h_m: Scalar, xi_a_m: Scalar) -> Any:
    """Whether the HV treats the AV as the vehicle ahead: ``xi_A >= xi_H``.

    The one leader rule, used by the simulated HV (floats: a bool) and by the MPC's
    prediction (CasADi symbols: a condition). Positions share the merged lane's
    coordinate (each relative to its own conflict point), so an AV still on the ramp but
    further along than the HV counts as ahead and the HV adapts to it, as the paper's
    interaction-aware model assumes.

    Args:
        xi_h_m: HV position relative to its conflict point [m].
        xi_a_m: AV position relative to its conflict point [m].
    """
    return xi_a_m >= xi_h_m


def velocity_tracking(v_mps: Scalar, v_ref_mps: Scalar, params: DriverParams) -> Scalar:
    """Paper eq. ``policy_velocity_tracking``: ``K_v (v_ref - v)`` [m/s^2] (unbounded)."""
    return params.k_v * (v_ref_mps - v_mps)


def vehicle_following(
    v_mps: Scalar,
    v_ref_mps: Scalar,
    gap_m: Scalar,
    v_lead_mps: Scalar,
    params: DriverParams,
) -> Scalar:
    """Paper eq. ``policy_velocity_following`` (continuous reading, see module doc).

    Args:
        v_mps: HV speed [m/s].
        v_ref_mps: HV reference speed [m/s].
        gap_m: front-to-front distance to the vehicle ahead ``d = s^A - s^H`` [m].
        v_lead_mps: speed of the vehicle ahead [m/s].
        params: driver gains.

    Returns:
        Acceleration [m/s^2] (unbounded).
    """
    free = velocity_tracking(v_mps, v_ref_mps, params)
    return fmin(free, gap_keeping(v_mps, gap_m, v_lead_mps, params))


def stopping(xi_m: Scalar, v_mps: Scalar, xi_stop_m: float, standstill_m: float = 0.5) -> Scalar:
    """Constant deceleration to come to rest at ``xi_stop`` [m/s^2] (unbounded).

    The distance left is floored at ``standstill_m`` [m] so the expression stays finite
    (and smooth for the NLP) once the vehicle has stopped at the line.
    """
    remaining_m = fmax(xi_stop_m - xi_m, standstill_m)
    return -(v_mps * v_mps) / (2.0 * remaining_m)


def bounded(u_mps2: Scalar, v_mps: Scalar, params: DriverParams, dt_s: float) -> Scalar:
    """Apply the driver's limits and keep the speed non-negative over a step of ``dt_s``."""
    u = clip(u_mps2, -params.brake_limit_mps2, params.accel_max_mps2)
    return no_reverse(v_mps, u, dt_s)


def policy_acceleration(
    policy: HumanPolicy,
    params: DriverParams,
    xi_h_m: Scalar,
    v_h_mps: Scalar,
    xi_a_m: Scalar,
    v_a_mps: Scalar,
    dt_s: float,
    av_ahead: object = False,
    hv_ahead: tuple[Scalar, Scalar] | None = None,
) -> Scalar:
    """The HV's acceleration under ``policy`` [m/s^2], with the driver's limits applied.

    Args:
        policy: the active policy.
        params: driver gains and limits.
        xi_h_m: HV position relative to its conflict point [m].
        v_h_mps: HV speed [m/s].
        xi_a_m: AV position relative to its conflict point [m].
        v_a_mps: AV speed [m/s].
        dt_s: step length the acceleration is held for [s].
        av_ahead: whether the AV is the vehicle ahead (``follow`` only): a bool in the
            simulator, a bool or a CasADi condition (:func:`av_leads`) in the MPC.
        hv_ahead: position [m] and speed [m/s] of the HV directly ahead on its lane, in
            its coordinate (``None``: none); every policy keeps its distance to it
            (:func:`gap_keeping`) and stays able to stop behind it
            (:func:`safe_following`).

    Returns:
        Bounded acceleration [m/s^2].
    """
    if policy.kind is PolicyKind.STOP:
        raw = stopping(xi_h_m, v_h_mps, policy.xi_stop_m, policy.standstill_m)
    elif policy.kind is PolicyKind.FOLLOW and (is_symbolic(av_ahead) or av_ahead):
        free = velocity_tracking(v_h_mps, policy.v_ref_mps, params)
        following = vehicle_following(v_h_mps, policy.v_ref_mps, xi_a_m - xi_h_m, v_a_mps, params)
        raw = if_else(av_ahead, following, free)
    else:
        raw = velocity_tracking(v_h_mps, policy.v_ref_mps, params)
    if hv_ahead is not None:
        xi_ahead, v_ahead = hv_ahead
        gap_m = xi_ahead - xi_h_m
        raw = fmin(raw, gap_keeping(v_h_mps, gap_m, v_ahead, params))
        raw = fmin(raw, safe_following(v_h_mps, gap_m, v_ahead, params, dt_s))
    return bounded(raw, v_h_mps, params, dt_s)


def gap_keeping(v_mps: Scalar, gap_m: Scalar, v_lead_mps: Scalar, params: DriverParams) -> Scalar:
    """The interaction term of vehicle following, ``K_v (v_lead - v) + K_d (d - d_ref)``.

    Args:
        v_mps: the follower's speed [m/s].
        gap_m: front-to-front distance to the vehicle ahead [m].
        v_lead_mps: its speed [m/s].
        params: the follower's gains.

    Returns:
        Acceleration [m/s^2] (unbounded).
    """
    return params.k_v * (v_lead_mps - v_mps) + params.k_d * (gap_m - params.d_ref_m)


#: Floor under the square root of :func:`safe_following` [m^2/s^2]: keeps its derivative
#: finite where no safe speed exists (the cap is then far below the braking limit and
#: the limit applies).
_SAFE_ROOT_FLOOR = 1e-6


def safe_following(
    v_mps: Scalar, gap_m: Scalar, v_lead_mps: Scalar, params: DriverParams, dt_s: float
) -> Scalar:
    """The largest acceleration [m/s^2] held for ``dt_s`` after which the HV can still
    stop, braking at its limit ``b``, ``safe_distance_m`` behind where the vehicle ahead
    stops if it brakes at ``b`` from now (Gipps' condition, as in SUMO's Krauss model the
    follower takes the vehicle ahead to brake no harder than itself).

    With ``w`` the speed after the step, the condition is ``dt (v + w) / 2 + w^2 / (2 b)
    <= d - safe_distance + v_lead^2 / (2 b)``; the largest ``w`` is ``-b dt / 2 +
    sqrt((b dt / 2)^2 + 2 b R)``, ``R = d - safe_distance + v_lead^2 / (2 b) - v dt / 2``.
    Braking at ``b`` keeps the follower's stopping point where it is and the leader's
    (braking no harder) never moves back, so once the condition holds it holds on every
    later step: no rear-end collision behind an HV that brakes within the follower's
    limit. Where no ``w >= 0`` satisfies it (``R < 0``: already too close) the cap is below
    ``-v / dt`` and the braking limit applies.

    Args:
        v_mps: the follower's speed [m/s].
        gap_m: front-to-front distance to the vehicle ahead [m].
        v_lead_mps: its speed [m/s].
        params: the follower's limits (``brake_limit_mps2``, ``safe_distance_m``).
        dt_s: step length the acceleration is held for [s].

    Returns:
        Acceleration [m/s^2] (unbounded).
    """
    b = params.brake_limit_mps2
    half = 0.5 * b * dt_s
    # (b dt / 2)^2 + 2 b R without dividing by b (a padded, unused NLP slot has b = 0)
    radicand = (
        half * half
        + 2.0 * b * (gap_m - params.safe_distance_m - 0.5 * v_mps * dt_s)
        + v_lead_mps * v_lead_mps
    )
    w_max = -half + sqrt(fmax(radicand, _SAFE_ROOT_FLOOR))
    return (w_max - v_mps) / dt_s

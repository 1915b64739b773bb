"""The HVs' rollout blind to the AV, evaluated as one compiled CasADi function.

The pruning's free HV (:meth:`~.pruning.OrderRelaxations.free_human`) and the joint
tree's fixed HV trajectories (:func:`~.joint_planner._roll_stream`) roll
:func:`~sumo_branch.models.humans.policy_acceleration` and
:func:`~sumo_branch.models.vehicle.step` forward step by step. On Python floats that is
~0.6 ms for 3 HVs over a 40-step horizon, per scenario; the joint planner's median
cycles (~10 ms with 3 HVs) spent ~1.5 ms there.

:func:`blind_rollout` builds that loop once per ``(number of HVs, steps, step length)``
and process from the *symbolic* form of the same two functions — the models are written
once for floats and symbols (:mod:`sumo_branch.models.sym`) — with every choice the
float loop makes by branching turned into a parameter selected by ``if_else``:
``pi_before`` or the policy after branching (per step and HV), ``stop`` or velocity
tracking, an HV ahead on the lane or none (and which), present or absent. One step is
built in Python and inlined ``N`` times by CasADi (build ~20 ms for 3 HVs, ~70 ms for
10), and it is evaluated on raw buffers (:class:`~.numeric.NumericFunction`): ~0.09 ms
for 3 HVs over 40 steps, packing included. The arithmetic is the float loop's: the same
IEEE operations in the same order, a selection adding exact zeros only, so the results
are bit-identical (``tests/test_rollouts.py`` compares them with the float loop).

``follow`` rolls as velocity tracking here: blind to the AV, the interaction-aware HV
only tracks its reference (``policy_acceleration`` with ``av_ahead=False``).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ...models.humans import DriverParams, HumanPolicy, PolicyKind, policy_acceleration
from ...models.vehicle import step
from .numeric import NumericFunction

#: Columns of the ``policies`` input, per HV: ``pi_before``'s then the later policy's.
_POLICY_FIELDS = 4  # is stop, v_ref [m/s], xi_stop [m], standstill [m]
#: Columns of the ``drivers`` input, per HV (:class:`DriverParams`' fields, in order).
_DRIVER_FIELDS = (
    "k_v",
    "k_d",
    "d_ref_m",
    "accel_max_mps2",
    "brake_limit_mps2",
    "safe_distance_m",
)


@dataclass(frozen=True)
class BlindRollout:
    """HV trajectories blind to the AV.

    Attributes:
        xi_m: ``(N + 1, H)`` positions at the prediction steps [m].
        v_mps: ``(N + 1, H)`` speeds [m/s].
        u_mps2: ``(N, H)`` the accelerations held over each step [m/s^2] (0 for an absent
            HV, which stays where it was put).
    """

    xi_m: np.ndarray
    v_mps: np.ndarray
    u_mps2: np.ndarray


def blind_rollout(
    xi0_m: Sequence[float],
    v0_mps: Sequence[float],
    present: Sequence[bool],
    drivers: Sequence[DriverParams],
    before: Sequence[HumanPolicy],
    after: Sequence[HumanPolicy],
    before_mask: np.ndarray,
    ahead_of: Sequence[int],
    dt_s: float,
) -> BlindRollout:
    """Roll ``H`` HVs forward blind to the AV, each keeping its distance to the HV ahead.

    Step ``k`` of HV ``i`` is ``policy_acceleration(policy, drivers[i], xi, v, 0, 0, dt,
    hv_ahead=(xi, v) of HV ahead_of[i])`` with ``policy = before[i]`` where
    ``before_mask[k, i]`` else ``after[i]``, then :func:`~sumo_branch.models.vehicle.step`.

    Args:
        xi0_m: per HV, its position now [m] (an absent HV: where it is put).
        v0_mps: per HV, its speed now [m/s] (an absent HV: 0).
        present: per HV, on the network (an absent HV does not move and leads nobody).
        drivers: per HV, its driver.
        before: per HV, its ``pi_before``.
        after: per HV, its policy after branching.
        before_mask: ``(N, H)``, nonzero where HV ``i`` follows ``pi_before`` at step ``k``.
        ahead_of: per HV, the HV directly ahead on its lane (``-1``: none).
        dt_s: step length [s].
    """
    mask = np.asarray(before_mask, dtype=float)
    n_steps, h_n = mask.shape
    leads = np.zeros((h_n, h_n))
    has_lead = np.zeros(h_n)
    for i, j in enumerate(ahead_of):
        if j >= 0 and present[j]:
            leads[i, j] = 1.0
            has_lead[i] = 1.0
    states = np.column_stack(
        [np.asarray(xi0_m, float), np.asarray(v0_mps, float), np.asarray(present, float), has_lead]
    )
    policies = np.array(
        [_policy_row(b) + _policy_row(a) for b, a in zip(before, after, strict=True)], dtype=float
    ).reshape(h_n, 2 * _POLICY_FIELDS)
    driver_rows = np.array(
        [[getattr(d, name) for name in _DRIVER_FIELDS] for d in drivers], dtype=float
    ).reshape(h_n, len(_DRIVER_FIELDS))
    function = _rollout_function(h_n, n_steps, float(dt_s))
    xi, v, u = function(states, leads, policies, driver_rows, mask)
    return BlindRollout(
        xi.reshape((n_steps + 1, h_n), order="F"),
        v.reshape((n_steps + 1, h_n), order="F"),
        u.reshape((n_steps, h_n), order="F"),
    )


def prepare_blind_rollout(h_n: int, n_steps: int, dt_s: float) -> None:
    """Build the rollout of ``h_n`` HVs over ``n_steps`` now (a planner does so when it
    is made, so that no timed cycle pays the build: ~10-50 ms)."""
    _rollout_function(h_n, n_steps, float(dt_s))


def _policy_row(policy: HumanPolicy) -> list[float]:
    return [
        1.0 if policy.kind is PolicyKind.STOP else 0.0,
        policy.v_ref_mps,
        policy.xi_stop_m,
        policy.standstill_m,
    ]


@functools.cache
def _rollout_function(h_n: int, n_steps: int, dt_s: float) -> NumericFunction:
    """The compiled rollout (one per process and shape; see the module doc).

    One step of every HV is built in Python (:func:`_one_step`) and inlined ``n_steps``
    times by CasADi, so the build costs ~ms, not one Python-level policy call per step.
    """
    states = ca.SX.sym("states", h_n, 4)
    leads = ca.SX.sym("leads", h_n, h_n)
    policies = ca.SX.sym("policies", h_n, 2 * _POLICY_FIELDS)
    driver_rows = ca.SX.sym("drivers", h_n, len(_DRIVER_FIELDS))
    mask = ca.SX.sym("before", n_steps, h_n)
    one_step = _one_step(h_n, dt_s)
    xi, v = states[:, 0], states[:, 1]
    xi_rows, v_rows, u_rows = [xi.T], [v.T], []
    for k in range(n_steps):
        xi, v, u = one_step(xi, v, mask[k, :].T, states[:, 2:], leads, policies, driver_rows)
        xi_rows.append(xi.T)
        v_rows.append(v.T)
        u_rows.append(u.T)
    function = ca.Function(
        f"blind_rollout_{h_n}x{n_steps}",
        [states, leads, policies, driver_rows, mask],
        [ca.vertcat(*xi_rows), ca.vertcat(*v_rows), ca.vertcat(*u_rows)],
        ["states", "leads", "policies", "drivers", "before"],
        ["xi", "v", "u"],
    )
    return NumericFunction(function)


def _one_step(h_n: int, dt_s: float) -> ca.Function:
    """Every HV's step ``(xi, v, before, flags, leads, policies, drivers) -> (xi+, v+, u)``
    (``flags``: present, has an HV ahead)."""
    xi_in = ca.SX.sym("xi", h_n)
    v_in = ca.SX.sym("v", h_n)
    before = ca.SX.sym("before", h_n)
    flags = ca.SX.sym("flags", h_n, 2)
    leads = ca.SX.sym("leads", h_n, h_n)
    policies = ca.SX.sym("policies", h_n, 2 * _POLICY_FIELDS)
    driver_rows = ca.SX.sym("drivers", h_n, len(_DRIVER_FIELDS))
    xi = [xi_in[i] for i in range(h_n)]
    v = [v_in[i] for i in range(h_n)]
    u, xi_next, v_next = [], [], []
    for i in range(h_n):
        driver = DriverParams(**{name: driver_rows[i, c] for c, name in enumerate(_DRIVER_FIELDS)})
        chosen = [
            ca.if_else(before[i], policies[i, c], policies[i, _POLICY_FIELDS + c])
            for c in range(_POLICY_FIELDS)
        ]
        is_stop, v_ref, xi_stop, standstill = chosen
        track = HumanPolicy("track", PolicyKind.TRACK, v_ref_mps=v_ref)
        stop = HumanPolicy("stop", PolicyKind.STOP, xi_stop_m=xi_stop, standstill_m=standstill)
        lead = (_select(leads, i, xi), _select(leads, i, v))
        by_kind = []
        for policy in (stop, track):
            alone = policy_acceleration(policy, driver, xi[i], v[i], 0.0, 0.0, dt_s)
            behind = policy_acceleration(policy, driver, xi[i], v[i], 0.0, 0.0, dt_s, hv_ahead=lead)
            by_kind.append(ca.if_else(flags[i, 1], behind, alone))
        u_i = ca.if_else(flags[i, 0], ca.if_else(is_stop, *by_kind), 0.0)
        xi_i, v_i = step(xi[i], v[i], u_i, dt_s)
        u.append(u_i)
        xi_next.append(ca.if_else(flags[i, 0], xi_i, xi[i]))
        v_next.append(ca.if_else(flags[i, 0], v_i, v[i]))
    # one policy evaluation per kind with and without the HV ahead share their terms
    outputs = ca.cse([ca.vertcat(*xi_next), ca.vertcat(*v_next), ca.vertcat(*u)])
    return ca.Function(
        "blind_step", [xi_in, v_in, before, flags, leads, policies, driver_rows], outputs
    )


def _select(one_hot: ca.SX, i: int, values: list[ca.SX]) -> ca.SX:
    """``values[j]`` for the ``j`` of row ``i``'s one (0 for a row of zeros): a sum of
    exact zeros and one exact product ``1 * values[j]``."""
    total = one_hot[i, 0] * values[0]
    for j in range(1, len(values)):
        total = total + one_hot[i, j] * values[j]
    return total

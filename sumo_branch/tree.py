"""The scenario tree of Branch MPC (paper section "Motion Planning Framework").

A root branch, in which the HV follows ``pi_before``, splits at the branching step
``k_br`` into ``J`` child branches, one per HV policy ``pi^j`` (merge: fast / keep / slow;
intersection: cross / stop; traffic light: green / red, branching when the *AV* reaches
its ``s_br``). For ``dt_obs`` after branching the AV cannot tell the branches apart, so
its inputs are equal across the children (observation constraints, paper eq.
``observation_constraints``); after ``t_br + dt_obs`` the realised branch is known and only
it remains, with probability 1 (paper eqs. ``cnt_prob_root_node``, ``cnt_prob_leaf_nodes``).

Representation. Every child branch carries the whole horizon; its first ``k_br`` steps
*are* the root. What the problem builder consumes, per prediction step ``k`` (input
``u_k``, held from ``t + k dt`` to ``t + (k + 1) dt``) and branch ``j``:

- ``hv_before[k, j]``: the HV's input at step ``k`` follows ``pi_before`` (``k < k_br``),
  else ``pi^j`` (at ``k_br`` it already follows ``pi^j``, paper eq.
  ``discretized_human_model_branching_states``);
- ``tied[k, j]``: the AV's input of branch ``j`` at step ``k`` equals the shared input,
  which is the input of the ``anchor`` branch (never tied to itself). Tying the inputs
  ``k < k_br + n_obs`` ties the states ``k <= k_br + n_obs`` — the root (``k <= k_br``)
  and the observation window. The first input is always shared unless the branch is
  known: the AV applies one input now;
- ``probability[j]``: the branch's weight in the objective (``sum_j P_j J_j``; the root
  segment, repeated in every child, thus counts with ``sum_j P_j = 1``). With
  ``from_model`` the builder replaces it by the decision model evaluated at the AV's
  predicted state at ``k_br`` (``probability`` then only seeds the initial guess);
- ``active[j]``: the branch's constraints apply (inactive: known not to happen, its
  constraints are relaxed, probability 0, tied to the realised branch).

Three phases, one constructor each: :meth:`ScenarioTree.before` (the HV has not
branched; ``k_br`` is predicted), :meth:`ScenarioTree.observing` (branched, not yet
known: the window's remaining steps) and :meth:`ScenarioTree.known` (one branch).

Helpers: :func:`branching_step` finds ``k_br`` on a predicted trajectory,
:func:`predict_before` rolls the HV forward under ``pi_before`` with the shared policy
function (it does not depend on the AV), :func:`observation_steps` turns ``dt_obs``
into steps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from .models.humans import DriverParams, HumanPolicy, policy_acceleration
from .models.vehicle import step

_TIME_TOL = 1e-9


class Phase(str, Enum):
    """Where the planning cycle is relative to the branching."""

    BEFORE = "before"
    """The HV (or the light) has not branched yet: root, then the children."""
    OBSERVING = "observing"
    """Branched, but the AV cannot tell which branch yet (inside ``dt_obs``)."""
    KNOWN = "known"
    """The realised branch is known: only it remains, with probability 1."""


@dataclass(frozen=True)
class ScenarioTree:
    """The tree of one planning cycle, as index masks over steps and branches.

    Attributes:
        branches: branch names, in the builder's order.
        n_steps: prediction steps ``N`` (inputs ``0..N-1``, states ``0..N``).
        phase: see :class:`Phase`.
        k_branch: first input step under ``pi^j`` (``0`` once branched; ``N`` or more:
            beyond the horizon).
        k_known: first input step at which the children's AV inputs may differ.
        anchor: the branch whose inputs are the shared inputs.
        realised: index of the known branch (``None`` unless :attr:`Phase.KNOWN`).
        hv_before: ``(N, J)`` bool, the HV follows ``pi_before`` at step ``k``.
        tied: ``(N, J)`` bool, branch ``j``'s AV input at ``k`` equals the anchor's.
        probability: ``(J,)`` branch probabilities (cost weights), summing to 1 unless a
            planner re-weights them (Contingency).
        from_model: the builder takes the probabilities from the decision model.
        active: ``(J,)`` bool, the branch's constraints apply.
    """

    branches: tuple[str, ...]
    n_steps: int
    phase: Phase
    k_branch: int
    k_known: int
    anchor: int
    realised: int | None
    hv_before: np.ndarray
    tied: np.ndarray
    probability: np.ndarray
    from_model: bool
    active: np.ndarray

    @property
    def n_branches(self) -> int:
        """``J``."""
        return len(self.branches)

    # -- the three phases -------------------------------------------------------------
    @classmethod
    def before(
        cls,
        branches: Sequence[str],
        n_steps: int,
        k_branch: int,
        n_obs: int,
        probability: Sequence[float],
        *,
        from_model: bool = False,
        tie_all: bool = False,
    ) -> ScenarioTree:
        """Before branching: root until ``k_branch``, children tied ``n_obs`` steps more.

        Args:
            branches: branch names.
            n_steps: prediction steps ``N``.
            k_branch: predicted branching step (``>= 0``; ``>= N``: beyond the horizon).
            n_obs: observation window ``dt_obs / dt`` [steps].
            probability: branch probabilities (see :attr:`probability`).
            from_model: probabilities from the decision model (intersection).
            tie_all: tie the children over the whole horizon (Robust MPC).
        """
        if k_branch < 0:
            raise ValueError(f"k_branch must be >= 0 before branching, got {k_branch}")
        k_known = n_steps if tie_all else k_branch + n_obs
        return cls._unknown(
            branches, n_steps, Phase.BEFORE, k_branch, k_known, probability, from_model
        )

    @classmethod
    def observing(
        cls,
        branches: Sequence[str],
        n_steps: int,
        n_obs_left: int,
        probability: Sequence[float],
        *,
        from_model: bool = False,
        tie_all: bool = False,
    ) -> ScenarioTree:
        """Branched, not yet known: every child follows ``pi^j``, tied ``n_obs_left`` steps.

        Args:
            branches: branch names.
            n_steps: prediction steps ``N``.
            n_obs_left: steps left in the observation window (at least 1 is used).
            probability: branch probabilities.
            from_model: probabilities from the decision model.
            tie_all: tie the children over the whole horizon (Robust MPC).
        """
        k_known = n_steps if tie_all else n_obs_left
        return cls._unknown(branches, n_steps, Phase.OBSERVING, 0, k_known, probability, from_model)

    @classmethod
    def known(
        cls, branches: Sequence[str], n_steps: int, realised: int, k_branch: int = 0
    ) -> ScenarioTree:
        """The realised branch is known: it alone is active, with probability 1.

        Args:
            branches: branch names.
            n_steps: prediction steps ``N``.
            realised: index of the known branch.
            k_branch: steps until the HV switches to it (``> 0`` only for a planner that
                knows the branch in advance, Prescient MPC).
        """
        n_branches = len(branches)
        if not 0 <= realised < n_branches:
            raise ValueError(f"realised branch {realised} not in 0..{n_branches - 1}")
        k = np.arange(n_steps)[:, None]
        others = np.arange(n_branches)[None, :] != realised
        return cls(
            branches=tuple(branches),
            n_steps=n_steps,
            phase=Phase.KNOWN,
            k_branch=max(k_branch, 0),
            k_known=0,
            anchor=realised,
            realised=realised,
            hv_before=np.broadcast_to(k < k_branch, (n_steps, n_branches)).copy(),
            tied=np.broadcast_to(others, (n_steps, n_branches)).copy(),
            probability=(~others[0]).astype(float),
            from_model=False,
            active=~others[0],
        )

    @classmethod
    def _unknown(
        cls,
        branches: Sequence[str],
        n_steps: int,
        phase: Phase,
        k_branch: int,
        k_known: int,
        probability: Sequence[float],
        from_model: bool,
    ) -> ScenarioTree:
        n_branches = len(branches)
        p = np.asarray(probability, dtype=float)
        if p.shape != (n_branches,):
            raise ValueError(f"{n_branches} branches but {p.size} probabilities")
        k_known = min(max(k_known, 1), n_steps)
        k = np.arange(n_steps)[:, None]
        not_anchor = np.arange(n_branches)[None, :] != 0
        return cls(
            branches=tuple(branches),
            n_steps=n_steps,
            phase=phase,
            k_branch=k_branch,
            k_known=k_known,
            anchor=0,
            realised=None,
            hv_before=np.broadcast_to(k < k_branch, (n_steps, n_branches)).copy(),
            tied=(k < k_known) & not_anchor,
            probability=p,
            from_model=from_model,
            active=np.ones(n_branches, dtype=bool),
        )

    # -- views ------------------------------------------------------------------------
    def onehot_branch_state(self) -> np.ndarray:
        """``(N + 1,)`` selector of the state at the branching step (clipped to ``N``)."""
        selector = np.zeros(self.n_steps + 1)
        selector[min(self.k_branch, self.n_steps)] = 1.0
        return selector

    def anchor_onehot(self) -> np.ndarray:
        """``(J,)`` selector of the anchor branch."""
        selector = np.zeros(self.n_branches)
        selector[self.anchor] = 1.0
        return selector


def observation_steps(dt_obs_s: float, dt_s: float) -> int:
    """The observation window in prediction steps, ``ceil(dt_obs / dt)``."""
    return max(0, math.ceil(dt_obs_s / dt_s - _TIME_TOL))


def steps_left(t_until_s: float, dt_s: float) -> int:
    """Whole steps from now until ``t_until_s`` from now [s] (``>= 0``, rounded up)."""
    return max(0, math.ceil(t_until_s / dt_s - _TIME_TOL))


def branching_step(xi_m: Sequence[float], xi_branch_m: float) -> int:
    """First step ``k`` with ``xi[k] >= xi_br`` (``len(xi)`` if never reached).

    Args:
        xi_m: predicted positions ``xi_0 .. xi_N`` [m].
        xi_branch_m: branching position ``s_br - s_conflict`` [m].

    Returns:
        The branching step, ``len(xi_m)`` when not reached within the horizon.
    """
    reached = np.nonzero(np.asarray(xi_m, dtype=float) >= xi_branch_m)[0]
    return int(reached[0]) if reached.size else len(xi_m)


def predict_before(
    policy: HumanPolicy,
    params: DriverParams,
    xi_m: float,
    v_mps: float,
    n_steps: int,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Roll the HV forward under ``pi_before`` (blind to the AV) for ``n_steps``.

    Uses :func:`~sumo_branch.models.humans.policy_acceleration`, the function the
    simulator drives the HV with; ``pi_before`` is velocity tracking, so the AV's state
    does not enter.

    Returns:
        ``(xi [m], v [m/s])``, each ``n_steps + 1`` long.
    """
    xi_k, v_k = float(xi_m), float(v_mps)  # Python floats: the models' fast path
    xi, v = [xi_k], [v_k]
    for _ in range(n_steps):
        u = float(policy_acceleration(policy, params, xi_k, v_k, 0.0, 0.0, dt_s))
        xi_k, v_k = step(xi_k, v_k, u, dt_s)
        xi.append(xi_k)
        v.append(v_k)
    return np.array(xi), np.array(v)

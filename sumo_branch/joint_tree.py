"""The scenario tree over several deciding HVs: joint modes, their probabilities, ties.

A *scenario* (a column of the tree) is one policy per HV; its probability is the product
of the HVs' probabilities (the HVs decide independently). HV ``i`` switches from
``pi_before`` to its scenario's policy at its own branching step ``k_branch_i`` and is
identified ``dt_obs`` later, at ``k_known_i``. The AV's input of scenario ``s`` at step
``k`` is the input of the first scenario (its *representative*) that agrees with ``s`` on
the modes of every HV identified by ``k`` (``k >= k_known_i``): before anybody is
identified all scenarios share one input, once everybody is, each has its own. With one
HV this is :class:`~sumo_branch.tree.ScenarioTree`'s root, observation window and
children (``tests/test_joint_tree.py`` checks the masks agree).

At most ``max_scenarios`` are kept, renormalised: the most probable — except that every
policy of every HV stays in at least one kept scenario where the slots allow (chosen
greedily, see :func:`_with_coverage`; with the merge's priors the 8 most probable of 27
already cover every pair), so the AV's plan always has a branch that is safe against
each HV's each policy. What guards the dropped
combinations beyond that: re-planning every period, and the tree shrinking to the
realised modes as the HVs are identified.

Pure NumPy: built by :mod:`sumo_branch.planners.mpc.joint_planner`, consumed by
:mod:`sumo_branch.planners.mpc.joint_problem` as parameters.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HumanModes:
    """One HV's part of a cycle's tree.

    Attributes:
        vehicle_id: its SUMO id.
        modes: the policy names it may follow after branching (one: known, or branching
            beyond the horizon, or absent).
        probability: ``(len(modes),)`` their probabilities (summing to 1).
        k_branch: first input step under its mode (``0``: branched; ``>= N``: never
            within the horizon).
        k_known: first input step at which the AV knows its mode (``>= 1`` unless known).
        present: it is on the network (else its rows are relaxed).
    """

    vehicle_id: str
    modes: tuple[str, ...]
    probability: np.ndarray
    k_branch: int
    k_known: int
    present: bool = True

    def __post_init__(self) -> None:
        p = np.asarray(self.probability, dtype=float)
        if p.shape != (len(self.modes),) or not self.modes:
            raise ValueError(f"{self.vehicle_id}: {len(self.modes)} modes, {p.size} probabilities")
        if np.any(p < 0) or abs(p.sum() - 1.0) > 1e-9:
            raise ValueError(f"{self.vehicle_id}: probabilities {p} do not sum to 1")
        object.__setattr__(self, "probability", p)

    @classmethod
    def single(cls, vehicle_id: str, mode: str, k_branch: int, present: bool = True) -> HumanModes:
        """An HV with one mode (known, or deciding beyond the horizon, or absent)."""
        return cls(vehicle_id, (mode,), np.ones(1), k_branch, 0, present)


@dataclass(frozen=True)
class JointTree:
    """A cycle's tree over the HVs' joint modes.

    Attributes:
        humans: each HV's modes and steps, in the scenario's order.
        n_steps: prediction steps ``N``.
        columns: per kept scenario, the mode index of each HV.
        probability: ``(S,)`` their probabilities (renormalised over the kept ones).
        representative: ``(N, S)`` the scenario whose free input scenario ``s`` applies
            at step ``k`` (itself where it is free).
        hv_before: ``(N, S, H)`` HV ``i`` follows ``pi_before`` at step ``k``.
        dropped: how many joint scenarios were not kept.
    """

    humans: tuple[HumanModes, ...]
    n_steps: int
    columns: tuple[tuple[int, ...], ...]
    probability: np.ndarray
    representative: np.ndarray
    hv_before: np.ndarray
    dropped: int

    @property
    def n_columns(self) -> int:
        """``S``, the kept scenarios."""
        return len(self.columns)

    def modes(self, column: int) -> tuple[str, ...]:
        """The policy names of a scenario, per HV."""
        return tuple(h.modes[m] for h, m in zip(self.humans, self.columns[column], strict=True))

    def label(self, column: int) -> str:
        """``fast/keep/slow``: the scenario's policies in the HVs' order."""
        return "/".join(self.modes(column))

    def tie_matrix(self) -> np.ndarray:
        """``(N, S, S)`` one-hot: ``T[k, s, r] = 1`` where scenario ``s`` applies ``r``'s input."""
        n, s = self.representative.shape
        matrix = np.zeros((n, s, s))
        k, col = np.meshgrid(np.arange(n), np.arange(s), indexing="ij")
        matrix[k, col, self.representative] = 1.0
        return matrix

    def tied_steps(self, column: int) -> int:
        """How many first steps scenario ``column`` shares its input with scenario 0."""
        shared = self.representative[:, column] == self.representative[:, 0]
        return int(np.argmin(shared)) if not shared.all() else self.n_steps

    def padded(self, n_columns: int) -> JointTree:
        """This tree with copies of the first scenario appended up to ``n_columns``: weight
        0 and tied to the first over the whole horizon, so they change nothing (an NLP
        built for ``n_columns`` solves a smaller tree)."""
        extra = n_columns - self.n_columns
        if extra < 0:
            raise ValueError(f"cannot pad {self.n_columns} scenarios to {n_columns}")
        if extra == 0:
            return self
        return JointTree(
            humans=self.humans,
            n_steps=self.n_steps,
            columns=self.columns + (self.columns[0],) * extra,
            probability=np.concatenate([self.probability, np.zeros(extra)]),
            representative=np.concatenate(
                [self.representative, np.zeros((self.n_steps, extra), dtype=int)], axis=1
            ),
            hv_before=np.concatenate(
                [self.hv_before, np.repeat(self.hv_before[:, :1, :], extra, axis=1)], axis=1
            ),
            dropped=self.dropped,
        )

    @classmethod
    def build(
        cls,
        humans: Sequence[HumanModes],
        n_steps: int,
        max_scenarios: int = 8,
        *,
        tie_all: bool = False,
    ) -> JointTree:
        """Enumerate, keep and tie the joint scenarios (see the module docstring).

        Args:
            humans: each HV's modes.
            n_steps: prediction steps ``N``.
            max_scenarios: at most this many scenarios are kept (``>= 1``).
            tie_all: one AV trajectory for every scenario (Robust MPC).
        """
        if max_scenarios < 1:
            raise ValueError(f"max_scenarios must be >= 1, got {max_scenarios}")
        humans = tuple(humans)
        every = list(itertools.product(*[range(len(h.modes)) for h in humans]))
        weight = np.array(
            [np.prod([h.probability[m] for h, m in zip(humans, c, strict=True)]) for c in every]
        )
        order = sorted(range(len(every)), key=lambda c: (-weight[c], c))
        kept = _with_coverage(order, every, humans, max_scenarios)
        kept.sort(key=lambda c: (-weight[c], c))  # the most probable first: the anchor
        columns = tuple(every[c] for c in kept)
        probability = weight[kept]
        probability = probability / probability.sum()
        k = np.arange(n_steps)
        hv_before = np.zeros((n_steps, len(columns), len(humans)), dtype=bool)
        for i, human in enumerate(humans):
            hv_before[:, :, i] = (k < human.k_branch)[:, None]
        representative = np.zeros((n_steps, len(columns)), dtype=int)
        if not tie_all:
            for step in range(n_steps):
                known = [i for i, h in enumerate(humans) if step >= h.k_known]
                first: dict[tuple[int, ...], int] = {}
                for s, column in enumerate(columns):
                    key = tuple(column[i] for i in known)
                    representative[step, s] = first.setdefault(key, s)
        return cls(
            humans=humans,
            n_steps=n_steps,
            columns=columns,
            probability=probability,
            representative=representative,
            hv_before=hv_before,
            dropped=len(every) - len(columns),
        )


def _with_coverage(
    order: list[int],
    every: list[tuple[int, ...]],
    humans: tuple[HumanModes, ...],
    max_scenarios: int,
) -> list[int]:
    """The ``max_scenarios`` scenarios to keep: the most probable, if they cover every HV's
    every policy; else the most probable one, then (greedily) the scenario adding the most
    uncovered (HV, policy) pairs — the most probable among equals
    — until every HV's every policy is in one or the slots run out, then the most probable
    of the rest.

    Args:
        order: scenario indices, most probable first.
        every: every scenario's mode indices.
        humans: the HVs.
        max_scenarios: how many to keep.
    """
    pairs = {(i, m) for i, h in enumerate(humans) for m in range(len(h.modes))}
    top = order[:max_scenarios]
    if all(any(every[c][i] == m for c in top) for i, m in pairs):
        return top  # the most probable already cover every pair
    kept = [order[0]]
    uncovered = pairs - set(enumerate(every[order[0]]))
    rank = {c: r for r, c in enumerate(order)}
    while uncovered and len(kept) < max_scenarios:
        best = max(
            (c for c in order if c not in kept),
            key=lambda c: (len(uncovered & set(enumerate(every[c]))), -rank[c]),
        )
        if not uncovered & set(enumerate(every[best])):
            break
        kept.append(best)
        uncovered -= set(enumerate(every[best]))
    for c in order:
        if len(kept) >= max_scenarios:
            break
        if c not in kept:
            kept.append(c)
    return kept

"""The parameters of one cycle's tree problems, typed, and their layout in the NLP.

Every tree NLP (:mod:`.problem`) takes its changing data as one flat parameter vector;
:class:`CycleParameters` names its blocks and fixes their shapes (``N`` steps, ``J``
branches), :meth:`CycleParameters.layout` is the order in which the NLP declares them,
and :meth:`CycleParameters.blocks` hands them to the packing.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np


@dataclass(frozen=True)
class CycleParameters:
    """The cycle's parameter values (arrays as floats).

    Attributes:
        x0_a: the AV's position and speed ``(2,)`` [m, m/s].
        u_prev: the AV's input applied last period [m/s^2].
        v_ref: the AV's reference speed [m/s].
        hv_before: ``(N, J)`` 1 where the HV follows ``pi_before``.
        tied: ``(N, J)`` 1 where branch ``j``'s input is the anchor's (observation ties).
        anchor: ``(J,)`` one-hot of the anchor branch.
        relax: ``(J,)`` 1 where a branch's safety rows are relaxed (inactive, no HV).
        p_fixed: ``(J,)`` the fixed branch probabilities (weights).
        from_model: 1 when the weights come from the decision model, else 0.
        branch_onehot: ``(N + 1,)`` one-hot of the branching step (sample and hold).
        x0_h: the HV's position and speed ``(2,)`` [m, m/s] (``None``: no HV in the tree).
        v_ref_h: ``(J,)`` reference speeds of the HV's policies [m/s].
        xi_stop_h: ``(J,)`` stopping positions of the HV's policies [m].
        v_ref_before: reference speed of ``pi_before`` [m/s].
        tube_ahead_m: ``(N,)`` added to the margin of the HV's safety rows of each step
            in the branches where the AV passes first [m] (against an HV ahead of its
            prediction, :mod:`sumo_branch.models.disturbance`; ``None``: none).
        tube_behind_m: the same where the AV waits for the HV (against one behind it).
    """

    x0_a: np.ndarray
    u_prev: float
    v_ref: float
    hv_before: np.ndarray
    tied: np.ndarray
    anchor: np.ndarray
    relax: np.ndarray
    p_fixed: np.ndarray
    from_model: float
    branch_onehot: np.ndarray
    x0_h: np.ndarray | None = None
    v_ref_h: np.ndarray | None = None
    xi_stop_h: np.ndarray | None = None
    v_ref_before: float | None = None
    tube_ahead_m: np.ndarray | None = None
    tube_behind_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if value is None:
                continue
            if isinstance(value, (int, float, np.floating)):
                object.__setattr__(self, item.name, float(value))
            else:
                object.__setattr__(self, item.name, np.asarray(value, dtype=float))

    @staticmethod
    def layout(n_steps: int, n_branches: int) -> tuple[tuple[str, int, int], ...]:
        """The blocks of the NLP's parameter vector in order: ``(name, rows, cols)``."""
        n, n_br = n_steps, n_branches
        return (
            ("x0_a", 2, 1),
            ("x0_h", 2, 1),
            ("u_prev", 1, 1),
            ("v_ref", 1, 1),
            ("hv_before", n, n_br),
            ("tied", n, n_br),
            ("anchor", n_br, 1),
            ("relax", n_br, 1),
            ("p_fixed", n_br, 1),
            ("from_model", 1, 1),
            ("branch_onehot", n + 1, 1),
            ("v_ref_h", n_br, 1),
            ("xi_stop_h", n_br, 1),
            ("v_ref_before", 1, 1),
            ("tube_ahead_m", n, 1),
            ("tube_behind_m", n, 1),
        )

    def blocks(self) -> dict[str, Any]:
        """The values by block name (blocks without a value are packed as zeros)."""
        return {
            item.name: getattr(self, item.name)
            for item in fields(self)
            if getattr(self, item.name) is not None
        }

    @property
    def anchor_branch(self) -> int:
        """Index of the anchor branch."""
        return int(np.argmax(self.anchor))

    def single(self, branch: int) -> CycleParameters:
        """The values of the one-branch problem of ``branch`` (no ties, no model)."""

        def pick(values: np.ndarray | None) -> np.ndarray | None:
            return None if values is None else np.array([float(values.ravel()[branch])])

        return replace(
            self,
            hv_before=self.hv_before[:, [branch]],
            tied=np.zeros_like(self.tied[:, [branch]]),
            anchor=np.array([1.0]),
            from_model=0.0,
            relax=pick(self.relax),
            p_fixed=pick(self.p_fixed),
            v_ref_h=pick(self.v_ref_h),
            xi_stop_h=pick(self.xi_stop_h),
        )

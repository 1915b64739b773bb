"""Mode inference: which policy an HV follows, from its observed accelerations.

After ``s_br`` an HV follows one of its policies ``pi^j``. Between two observations
``dt`` apart the AV sees its speed change, an observed acceleration
``a = (v' - v) / dt``; under policy ``j`` the model predicts ``u_j``
(:func:`~sumo_branch.models.humans.policy_acceleration` on the earlier states, the one
definition the simulator and the MPC use). With a normal error of standard deviation
``sigma`` the likelihood is ``exp(-(a - u_j)^2 / (2 sigma^2))``, and the posterior is
updated recursively (Bayes), then floored: no mode's probability drops below ``floor``
(renormalised after), so a mode that looked wrong can come back when the HV's motion
says so. A mode is *known* once its posterior reaches ``threshold``; the planner then
plans for it alone (and again for every mode should its posterior fall back).

Pure NumPy: used by :mod:`sumo_branch.planners.inferring`, which feeds the AV's
observations in.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .humans import DriverParams, HumanPolicy, PolicyKind, av_leads, policy_acceleration

__all__ = ["ModePosterior", "floored", "mode_likelihoods", "predicted_accelerations"]


def predicted_accelerations(
    policies: Sequence[HumanPolicy],
    params: DriverParams,
    xi_h_m: float,
    v_h_mps: float,
    xi_a_m: float,
    v_a_mps: float,
    dt_s: float,
    hv_ahead: tuple[float, float] | None = None,
) -> np.ndarray:
    """Each policy's acceleration [m/s^2] on the given states (the AV ahead per
    :func:`~sumo_branch.models.humans.av_leads`).

    Args:
        policies: the HV's policies after ``s_br``.
        params: its driver's gains and limits (the planner's belief).
        xi_h_m: HV position relative to its conflict point [m].
        v_h_mps: HV speed [m/s].
        xi_a_m: AV position relative to the same conflict [m] (``inf``: none).
        v_a_mps: AV speed [m/s].
        dt_s: step the acceleration is held for [s].
        hv_ahead: position [m] and speed [m/s] of the HV ahead on its lane (``None``: none).
    """
    av_ahead = bool(av_leads(xi_h_m, xi_a_m)) and np.isfinite(xi_a_m)
    return np.array(
        [
            float(
                policy_acceleration(
                    policy,
                    params,
                    xi_h_m,
                    v_h_mps,
                    xi_a_m,
                    v_a_mps,
                    dt_s,
                    av_ahead=av_ahead and policy.kind is PolicyKind.FOLLOW,
                    hv_ahead=hv_ahead,
                )
            )
            for policy in policies
        ]
    )


def mode_likelihoods(
    observed_mps2: float, predicted_mps2: np.ndarray, sigma_mps2: float
) -> np.ndarray:
    """Normal likelihoods of one observed acceleration under each mode (unnormalised)."""
    z = (observed_mps2 - np.asarray(predicted_mps2, dtype=float)) / sigma_mps2
    return np.exp(-0.5 * z * z)


def floored(probability: np.ndarray, floor: float) -> np.ndarray:
    """``probability`` with no entry below ``floor`` (renormalised; exact for ``floor``
    below ``1 / len``: the raised entries sit at ``floor`` after renormalising)."""
    p = np.asarray(probability, dtype=float)
    p = p / p.sum()
    low = p < floor
    while low.any() and not low.all():
        # raise the low ones to the floor, scale the others into what is left; one
        # scaled below the floor joins the low ones (at most len(p) rounds)
        out = np.where(low, floor, p * (1.0 - floor * low.sum()) / p[~low].sum())
        newly = (out < floor - 1e-15) & ~low
        if not newly.any():
            return out
        low |= newly
    return p


@dataclass
class ModePosterior:
    """One HV's posterior over its modes, updated observation by observation.

    Attributes:
        names: the modes (the HV's policies), in the planner's branch order.
        probability: the current posterior.
        sigma_mps2: standard deviation of an observed acceleration [m/s^2].
        floor: lowest posterior of any mode.
        threshold: a mode is known once its posterior reaches it.
        updates: how many observations went in.
    """

    names: tuple[str, ...]
    probability: np.ndarray
    sigma_mps2: float
    floor: float
    threshold: float
    updates: int = 0

    @classmethod
    def start(
        cls,
        names: Sequence[str],
        prior: Sequence[float],
        sigma_mps2: float,
        floor: float,
        threshold: float,
    ) -> ModePosterior:
        """The posterior at branching: the prior (floored)."""
        return cls(
            tuple(names),
            floored(np.asarray(prior, dtype=float), floor),
            sigma_mps2,
            floor,
            threshold,
        )

    def update(self, observed_mps2: float, predicted_mps2: np.ndarray) -> None:
        """Bayes with one observed acceleration and each mode's prediction [m/s^2]."""
        joint = self.probability * mode_likelihoods(observed_mps2, predicted_mps2, self.sigma_mps2)
        total = joint.sum()
        if not np.isfinite(total) or total <= 0.0:
            return  # every mode is far off (e.g. a collision): the evidence says nothing
        self.probability = floored(joint / total, self.floor)
        self.updates += 1

    @property
    def known(self) -> str | None:
        """The mode whose posterior reached the threshold (``None``: none yet)."""
        j = int(np.argmax(self.probability))
        return self.names[j] if self.probability[j] >= self.threshold else None

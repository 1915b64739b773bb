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

**A late switch** (``switch_delay_max_s`` > 0): the belief may allow that the HV reacts
late to its own decision, still driving ``pi_before`` for a delay uniform in
``[0, switch_delay_max_s]`` after ``s_br``. The posterior then carries one more
hypothesis, *not switched yet* (probability ``pending``, 1 at branching), whose
prediction is ``pi_before``'s: before each observation the HVs that switch in the
interval (hazard ``dt / (switch_delay_max_s - elapsed)``) move from it to the modes in
the prior's proportions, then Bayes weighs every hypothesis, ``pi_before`` included. The
modes' probabilities (what the planner branches on) are conditional on the switch; a
mode is known once its *joint* probability ``(1 - pending) p_j`` reaches the threshold,
so an HV whose motion is still ``pi_before``'s is not taken for the mode that looks
alike. With ``switch_delay_max_s = 0`` (the default, the paper's HV) ``pending`` is 0
and the update is the plain one.

Pure NumPy: used by :mod:`sumo_branch.planners.inferring`, which feeds the AV's
observations in.
"""

from __future__ import annotations

import math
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
        switch_delay_max_s: the longest late switch the belief allows [s] (0: none).
        pending: probability that the HV still drives ``pi_before``.
        elapsed_s: time since branching of the last update [s].
        prior: the modes' prior (floored), where switching HVs go.
    """

    names: tuple[str, ...]
    probability: np.ndarray
    sigma_mps2: float
    floor: float
    threshold: float
    updates: int = 0
    switch_delay_max_s: float = 0.0
    pending: float = 0.0
    elapsed_s: float = 0.0
    prior: np.ndarray | None = None

    @classmethod
    def start(
        cls,
        names: Sequence[str],
        prior: Sequence[float],
        sigma_mps2: float,
        floor: float,
        threshold: float,
        switch_delay_max_s: float = 0.0,
    ) -> ModePosterior:
        """The posterior at branching: the prior (floored); with a late switch allowed,
        every HV still drives ``pi_before`` (``pending = 1``)."""
        if not switch_delay_max_s >= 0.0 or not math.isfinite(switch_delay_max_s):
            raise ValueError(
                f"switch_delay_max_s must be finite and >= 0, got {switch_delay_max_s}"
            )
        start = floored(np.asarray(prior, dtype=float), floor)
        return cls(
            tuple(names),
            start,
            sigma_mps2,
            floor,
            threshold,
            switch_delay_max_s=switch_delay_max_s,
            pending=1.0 if switch_delay_max_s > 0.0 else 0.0,
            prior=start.copy(),
        )

    def update(
        self,
        observed_mps2: float,
        predicted_mps2: np.ndarray,
        dt_s: float = 0.0,
        before_mps2: float | None = None,
    ) -> None:
        """Bayes with one observed acceleration and each mode's prediction [m/s^2].

        Args:
            observed_mps2: the acceleration seen over the last ``dt_s`` [m/s^2].
            predicted_mps2: each mode's prediction on the states at its start [m/s^2].
            dt_s: the time it covers [s] (moves the late switch on).
            before_mps2: ``pi_before``'s prediction on the same states [m/s^2]; needed
                while ``pending`` > 0.
        """
        if self.pending > 0.0:
            self._update_pending(observed_mps2, predicted_mps2, dt_s, before_mps2)
            return
        joint = self.probability * mode_likelihoods(observed_mps2, predicted_mps2, self.sigma_mps2)
        total = joint.sum()
        if not np.isfinite(total) or total <= 0.0:
            return  # every mode is far off (e.g. a collision): the evidence says nothing
        self.probability = floored(joint / total, self.floor)
        self.updates += 1

    def _update_pending(
        self,
        observed_mps2: float,
        predicted_mps2: np.ndarray,
        dt_s: float,
        before_mps2: float | None,
    ) -> None:
        """The update while the HV may still drive ``pi_before`` (see the module)."""
        if before_mps2 is None:
            raise ValueError("a late switch is allowed: pi_before's prediction is needed")
        assert self.prior is not None
        remaining = self.switch_delay_max_s - self.elapsed_s
        hazard = 1.0 if remaining <= dt_s else dt_s / remaining
        self.elapsed_s += dt_s
        switched = self.pending * hazard
        modes = (1.0 - self.pending) * self.probability + switched * self.prior
        pending = self.pending - switched
        likelihood = mode_likelihoods(observed_mps2, predicted_mps2, self.sigma_mps2)
        modes = modes * likelihood
        pending *= float(
            mode_likelihoods(observed_mps2, np.array([before_mps2]), self.sigma_mps2)[0]
        )
        total = modes.sum() + pending
        if not np.isfinite(total) or total <= 0.0:
            return  # every hypothesis is far off: the evidence says nothing
        if modes.sum() > 0.0:
            self.probability = floored(modes / modes.sum(), self.floor)
        self.pending = pending / total
        self.updates += 1

    @property
    def known(self) -> str | None:
        """The mode whose (joint) posterior reached the threshold (``None``: none yet)."""
        j = int(np.argmax(self.probability))
        return (
            self.names[j] if (1.0 - self.pending) * self.probability[j] >= self.threshold else None
        )

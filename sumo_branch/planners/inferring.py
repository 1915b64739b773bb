"""Mode inference in front of any planner (``planner.observation = "inferred"``).

The world's label of an HV's policy (handed over ``dt_obs`` after branching, the paper's
assumption) never reaches the planner: :class:`InferringPlanner` replaces it, every
cycle, by what the AV can tell from the HV's motion (:mod:`sumo_branch.models.inference`):

- before ``s_br`` (seen from the HV's position) there is nothing to infer;
- at branching the posterior starts from the planner's prior — the decision's fixed
  probabilities, or the crossing model on the last states before branching;
- each later cycle adds the observed acceleration since the last one
  (``(v - v_prev) / dt``) against each policy's prediction on the last cycle's states
  (with the believed driver, the AV and the HV ahead as they were); updates stop once the
  AV has left the HV's conflict zone (a stopped HV then goes on, which says nothing
  about its decision);
- with ``inference.switch_delay_max_s`` > 0 the HV may still drive ``pi_before`` for
  up to that long after branching, one more hypothesis of the posterior (see
  :class:`~sumo_branch.models.inference.ModePosterior`);
- the posterior goes to the planner as the branch probabilities
  (``HumanObservation.posterior``), and a policy whose posterior reaches the threshold
  as the known branch.

The plan's ``info["inference"]`` holds, per HV id, the posterior and the known policy.
Prescient MPC still reads ``oracle_branch`` (it knows the world's draw).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from ..models.inference import ModePosterior, predicted_accelerations
from ..scenario import index_ahead
from .base import (
    HumanObservation,
    Observation,
    Plan,
    Planner,
    PlannerWrapper,
    observed_humans,
)

if TYPE_CHECKING:
    from ..scenario import HumanVehicle, Scenario

__all__ = ["InferringPlanner"]


class InferringPlanner(PlannerWrapper):
    """A planner whose HV policy labels come from mode inference.

    Args:
        inner: the planner that plans on the inferred observations.
        scenario: the planner's scenario (its belief: policies, driver, decision).
        only: infer these HVs (indices) and pass the others' labels on (``None``: all).
    """

    OWN = PlannerWrapper.OWN | {
        "only",
        "scenario",
        "settings",
        "kind",
        "dt_sim_s",
        "_posteriors",
        "_pre_branch",
        "_previous",
        "_vehicles",
    }

    def __init__(self, inner: Planner, scenario: Scenario, only: set[int] | None = None) -> None:
        super().__init__(inner)
        self.only = only
        self.scenario = scenario
        self.settings = scenario.settings.planner.inference
        self.kind = scenario.conflict_kind
        self.dt_sim_s = scenario.settings.step_s
        self._posteriors: dict[int, ModePosterior] = {}
        self._pre_branch: dict[int, tuple[float, float, float, float]] = {}
        self._previous: Observation | None = None
        # the vehicle each HV's posterior is about (a place of the traffic changes it)
        self._vehicles: dict[int, str] = {}

    def plan(self, observation: Observation) -> Plan:
        """Plan on ``observation`` with the labels replaced by the inferred ones."""
        if len(observed_humans(observation)) != len(self.scenario.humans):
            return self.inner.plan(observation)  # no HV observed: nothing to infer
        humans = tuple(
            self._infer(i, human, seen, observation)
            if self.only is None or i in self.only
            else seen
            for i, (human, seen) in enumerate(
                zip(self.scenario.humans, observed_humans(observation), strict=True)
            )
        )
        first = humans[0] if humans else None
        inferred = replace(
            observation,
            humans=humans if observation.humans else (),
            branch=None if first is None else first.branch,
            branch_posterior=None if first is None else first.posterior,
        )
        self._previous = replace(observation, humans=observed_humans(observation))
        plan = self.inner.plan(inferred)
        summary = {
            seen.vehicle_id: {
                "posterior": None
                if seen.posterior is None
                else [round(p, 6) for p in seen.posterior],
                "known": seen.branch,
            }
            for i, seen in enumerate(humans)
            if self.only is None or i in self.only
        }
        return replace(plan, info={**plan.info, "inference": summary})

    # -- one HV -----------------------------------------------------------------------
    def _infer(
        self, i: int, human: HumanVehicle, seen: HumanObservation, observation: Observation
    ) -> HumanObservation:
        if self._vehicles.get(i) != seen.vehicle_id:  # another vehicle: start afresh
            self._vehicles[i] = seen.vehicle_id
            self._posteriors.pop(i, None)
            self._pre_branch.pop(i, None)
        if seen.state is None:
            self._posteriors.pop(i, None)
            return replace(seen, branch=None, posterior=None)
        if not seen.branched:
            self._posteriors.pop(i, None)
            self._pre_branch[i] = (
                seen.state.xi_m,
                seen.state.v_mps,
                seen.ego_xi_m,
                observation.ego.v_mps,
            )
            return replace(seen, branch=None, posterior=None)
        posterior = self._posteriors.get(i)
        if posterior is None:
            posterior = self._start(i, human, seen, observation)
            self._posteriors[i] = posterior
        else:
            self._update(i, human, posterior, observation)
        return replace(
            seen,
            branch=posterior.known,
            posterior=tuple(float(p) for p in posterior.probability),
        )

    def _start(
        self, i: int, human: HumanVehicle, seen: HumanObservation, observation: Observation
    ) -> ModePosterior:
        """The posterior at branching: the planner's prior probabilities."""
        names = tuple(p.name for p in human.policies)
        fixed = self.scenario.settings.planner.fixed_probabilities
        prior = self.kind.prior_probabilities(human.decision, names, fixed)
        if prior is None:  # the crossing model, on the last states before branching
            assert seen.state is not None
            xi_h, v_h, xi_a, v_a = self._pre_branch.get(
                i, (seen.state.xi_m, seen.state.v_mps, seen.ego_xi_m, observation.ego.v_mps)
            )
            p_cross = self.kind.crossing_probability(self.scenario, xi_h, v_h, xi_a, v_a, human)
            prior = np.asarray(self.kind.model_probabilities(names, p_cross), dtype=float)
        s = self.settings
        return ModePosterior.start(
            names, prior, s.sigma_mps2, s.floor, s.threshold, s.switch_delay_max_s
        )

    def _update(
        self, i: int, human: HumanVehicle, posterior: ModePosterior, observation: Observation
    ) -> None:
        """Bayes with the acceleration observed since the last cycle."""
        previous = self._previous
        if previous is None:
            return
        before, now = previous.humans[i], observed_humans(observation)[i]
        if before.state is None or now.state is None or not before.branched:
            return
        if before.vehicle_id != now.vehicle_id:
            return
        dt = observation.t_s - previous.t_s
        if dt <= 0.0:
            return
        if self.kind.resumed_policy(human.decision) is not None and self._av_cleared(
            human, before.ego_xi_m
        ):
            return  # a stopped HV goes on now: its motion no longer tells its decision
        observed = (now.state.v_mps - before.state.v_mps) / dt
        policies = (*human.policies, human.policy_before) if posterior.pending else human.policies
        predicted = predicted_accelerations(
            policies,
            human.settings.driver.params(),
            before.state.xi_m,
            before.state.v_mps,
            before.ego_xi_m,
            previous.ego.v_mps,
            self.dt_sim_s,
            hv_ahead=self._hv_ahead(i, previous),
        )
        if posterior.pending:  # the late switch's hypothesis: pi_before's prediction last
            posterior.update(observed, predicted[:-1], dt, float(predicted[-1]))
        else:
            posterior.update(observed, predicted)

    def _av_cleared(self, human: HumanVehicle, ego_xi_m: float) -> bool:
        """The AV's rear has left the conflict zone on its route."""
        length = self.scenario.settings.ego.length_m
        return ego_xi_m - length > human.ego_conflict.zone_length_m

    def _hv_ahead(self, i: int, observation: Observation) -> tuple[float, float] | None:
        """The nearest HV ahead of HV ``i`` on its lane in ``observation`` (``None``: none)."""
        states = [seen.state for seen in observation.humans]
        j = index_ahead(self.scenario.humans, i, [None if st is None else st.xi_m for st in states])
        if j is None:
            return None
        ahead = states[j]
        assert ahead is not None
        return ahead.xi_m, ahead.v_mps

"""Each HV's tube at a crossing, fed with the planner's observations.

The model is :mod:`sumo_branch.models.disturbance`; this is the planners' side of it:
one :class:`~sumo_branch.models.disturbance.DeviationTube` per HV of the scenario,
given each cycle the HV's observed speed against the replay of the last period under
the belief's policies, the AV moving with the input it applied. Both tree planners
(one HV, several) use it; the tube is zero in a world that is the belief.

Only at a crossing (conflict kinds with an HV and no shared lane): at a merge the safety
layer checks every plan's gap to the HV ahead. A period in which the HV has another HV
ahead on its lane, or a new vehicle in its place, adds no residual (the replay knows no
leader); a gone HV's tube is reset.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ...models.disturbance import DeviationTube
from ...scenario import index_ahead
from ..base import Observation, observed_humans

if TYPE_CHECKING:
    from ...scenario import Scenario

__all__ = ["ObservedTubes"]


class ObservedTubes:
    """The tubes of a scenario's HVs (inactive where the kind or ``kappa = 0`` says so).

    Args:
        scenario: the planner's scenario (its belief).
    """

    def __init__(self, scenario: Scenario) -> None:
        settings = scenario.settings.planner.tube
        kind = scenario.conflict_kind
        self.scenario = scenario
        self.active = (
            settings.kappa > 0.0
            and bool(scenario.humans)
            and kind.needs_human
            and not kind.shares_lane_after
        )
        step_s = scenario.settings.step_s
        self.tubes = [
            DeviationTube(settings.kappa, step_s, settings.cap_s, settings.window)
            for _ in scenario.humans
        ]
        # per HV: the policies it may drive over a period, and the believed driver
        self._candidates = [
            [h.policy_before, *h.policies, *filter(None, [kind.resumed_policy(h.decision)])]
            for h in scenario.humans
        ]
        self._params = [h.settings.driver.params() for h in scenario.humans]
        self._previous: Observation | None = None

    def observe(self, observation: Observation) -> None:
        """Add the period since the last observation to every HV's tube."""
        if not self.active:
            return
        before, self._previous = self._previous, observation
        now = observed_humans(observation)
        if before is None:
            return
        then = observed_humans(before)
        period = observation.t_s - before.t_s
        if period <= 0.0 or len(then) != len(now):
            return
        positions = [None if seen.state is None else seen.state.xi_m for seen in then]
        for i, (old, new) in enumerate(zip(then, now, strict=False)):
            tube = self.tubes[i]
            if new.state is None or new.vehicle_id != old.vehicle_id:
                tube.reset()
                continue
            if old.state is None or index_ahead(self.scenario.humans, i, positions) is not None:
                continue
            tube.observe(
                self._candidates[i],
                self._params[i],
                (old.state.xi_m, old.state.v_mps, old.ego_xi_m, before.ego.v_mps),
                observation.ego_u_prev_mps2,
                new.state.v_mps,
                period,
            )

    def margins(self, i: int, t_s: np.ndarray, early: bool) -> np.ndarray:
        """HV ``i``'s tube [m] at prediction times ``t_s`` [s] after now, against it
        ahead of its prediction (``early``) or behind it; zeros when inactive."""
        if not self.active:
            return np.zeros(np.shape(t_s))
        return self.tubes[i].margins(np.asarray(t_s, dtype=float), early)

    def adopt(self, other: ObservedTubes) -> None:
        """Take over another planner's tubes (its history)."""
        self.tubes, self._previous = other.tubes, other._previous

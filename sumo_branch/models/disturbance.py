"""How far the world's HV departs from the belief, and the tube that guards against it.

The planner predicts an HV with the belief's policies; a world whose driver differs
(``[world]``: acceleration noise, a reaction delay, other gains, SUMO's driver) brings
it a little earlier or later than predicted. At a crossing the planner's own constraint
is the only thing between a planned exit and the HV's arrival, and the optimal plan
leaves the zone with the constraint's centimetre to spare; a world that is a few
centimetres early then catches the AV inside the zone's margin.

:class:`DeviationTube` measures the departure and turns it into a margin:

- every planning period, the HV's observed speed is compared with what each of the
  belief's policies (and ``pi_before``, and the resumed policy) would have given over
  that period, replayed SUMO step by SUMO step exactly as the simulator drives the HV
  (the AV moving with the input it applied); the smallest difference is the period's
  residual (a policy switch inside the period gives one outlier, hence the median
  below);
- the residuals of the last ``window`` periods give a robust estimate of a white
  acceleration noise *per side*: an HV ahead of its prediction (``early``, positive
  residuals) endangers an AV that passes first, one behind it (``late``) an AV that
  waits for it to clear. Per side, ``sigma = median r / 0.6745 / (h sqrt(n))`` over the
  residuals of that sign (a normal's half has median ``0.6745 sigma``; ``n`` SUMO steps
  of ``h`` per period), and zero while fewer than a quarter of the window (at least
  two) have that sign — so a policy switch inside one period, one outlier, is not a
  departure, and a driver that is only ever slower (SUMO's Krauss dawdling, a yielding
  driver) widens only the tube of the order it endangers;
- the tube at prediction time ``t`` is ``kappa * sigma * sqrt(h t^3 / 3)`` — ``kappa``
  standard deviations of the position of a speed that random-walks with that noise,
  ignoring the driver's feedback (conservative), ``t`` capped at ``cap_s`` (beyond it
  the plan is solved again many times before it matters).

In a world that is the belief every residual is zero to SUMO's arithmetic (below
``RESIDUAL_FLOOR_MPS``), the tube is exactly zero, and the plans are bit for bit those
without it.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from .humans import DriverParams, HumanPolicy, av_leads, policy_acceleration
from .vehicle import step

__all__ = ["RESIDUAL_FLOOR_MPS", "DeviationTube", "replayed_speed"]

#: Speed residuals [m/s] below this are SUMO's arithmetic, not the world's departure.
RESIDUAL_FLOOR_MPS = 1.0e-6
#: Median absolute value of a standard normal.
_MEDIAN_ABS_NORMAL = 0.6744897501960817


def replayed_speed(
    policy: HumanPolicy,
    params: DriverParams,
    xi_h_m: float,
    v_h_mps: float,
    xi_a_m: float,
    v_a_mps: float,
    u_a_mps2: float,
    n_steps: int,
    step_s: float,
) -> float:
    """The HV's speed [m/s] after ``n_steps`` SUMO steps of ``policy``, replayed as the
    simulator drives it (:class:`~sumo_branch.agents.HumanAgent`): the policy's
    acceleration on both vehicles' states at the start of every step, the AV holding
    ``u_a_mps2``.

    Args:
        policy: the HV's policy over the period.
        params: the belief's driver gains and limits.
        xi_h_m: HV position relative to its conflict point at the period's start [m].
        v_h_mps: HV speed then [m/s].
        xi_a_m: AV position relative to the same conflict (``inf``: none) [m].
        v_a_mps: AV speed [m/s].
        u_a_mps2: the AV's acceleration over the period [m/s^2].
        n_steps: SUMO steps in the period.
        step_s: SUMO step length [s].
    """
    xi_h, v_h, xi_a, v_a = xi_h_m, v_h_mps, xi_a_m, v_a_mps
    for _ in range(n_steps):
        ahead = math.isfinite(xi_a) and bool(av_leads(xi_h, xi_a))
        u_h = float(
            policy_acceleration(policy, params, xi_h, v_h, xi_a, v_a, step_s, av_ahead=ahead)
        )
        xi_h, v_h = step(xi_h, v_h, u_h, step_s)
        if math.isfinite(xi_a):
            xi_a, v_a = step(xi_a, v_a, max(u_a_mps2, -v_a / step_s), step_s)
    return float(v_h)


class DeviationTube:
    """Running estimate of the HV's departure from the belief, and its safety tube.

    Args:
        kappa: standard deviations the tube covers (0: no tube).
        step_s: SUMO step length ``h`` [s].
        cap_s: the tube grows with the prediction time up to this [s].
        window: periods whose residuals the estimate uses.
    """

    def __init__(self, kappa: float, step_s: float, cap_s: float = 1.0, window: int = 10) -> None:
        if kappa < 0.0 or step_s <= 0.0 or cap_s < 0.0 or window < 1:
            raise ValueError("DeviationTube needs kappa >= 0, step_s > 0, cap_s >= 0, window >= 1")
        self.kappa = kappa
        self.step_s = step_s
        self.cap_s = cap_s
        self.window = window
        self._residuals: deque[float] = deque(maxlen=window)
        self._steps_per_period = 1

    def reset(self) -> None:
        """Forget every residual (a new HV, or none)."""
        self._residuals.clear()

    def add(self, residual_mps: float, steps_per_period: int) -> None:
        """One period's signed speed residual [m/s], observed minus predicted (of the
        candidate policy that predicted best): > 0, the HV is ahead of its prediction."""
        self._steps_per_period = max(1, steps_per_period)
        self._residuals.append(0.0 if abs(residual_mps) < RESIDUAL_FLOOR_MPS else residual_mps)

    def observe(
        self,
        candidates: Sequence[HumanPolicy],
        params: DriverParams,
        before: tuple[float, float, float, float],
        u_a_mps2: float,
        v_h_now_mps: float,
        period_s: float,
    ) -> float:
        """Add the period's residual: the observed speed against each candidate's replay.

        Args:
            candidates: the policies the HV may have driven over the period.
            params: the belief's driver.
            before: ``(xi_h, v_h, xi_a, v_a)`` at the period's start [m, m/s, m, m/s].
            u_a_mps2: the AV's applied acceleration over the period [m/s^2].
            v_h_now_mps: the HV's observed speed now [m/s].
            period_s: the period's length [s].

        Returns:
            The residual added [m/s].
        """
        n = max(1, round(period_s / self.step_s))
        xi_h, v_h, xi_a, v_a = before
        residuals = [
            v_h_now_mps - replayed_speed(p, params, xi_h, v_h, xi_a, v_a, u_a_mps2, n, self.step_s)
            for p in candidates
        ]
        residual = min(residuals, key=abs)
        self.add(residual, n)
        return residual

    def sigma_mps2(self, early: bool) -> float:
        """Estimated white acceleration noise per SUMO step [m/s^2] of one side: the HV
        ahead of its prediction (``early``) or behind it; 0 without enough residuals."""
        if self.kappa == 0.0:
            return 0.0
        side = [r if early else -r for r in self._residuals]
        side = [r for r in side if r > 0.0]
        if len(side) < max(2, self.window // 4):
            return 0.0
        median = float(np.median(np.asarray(side)))
        return median / _MEDIAN_ABS_NORMAL / (self.step_s * math.sqrt(self._steps_per_period))

    def margins(self, t_s: np.ndarray, early: bool) -> np.ndarray:
        """The tube [m] at prediction times ``t_s`` [s] after now against an HV ahead of
        its prediction (``early``: for the orders where the AV passes first) or behind
        it (the AV waits for it)."""
        t = np.minimum(np.maximum(np.asarray(t_s, dtype=float), 0.0), self.cap_s)
        sigma = self.sigma_mps2(early)
        if sigma == 0.0:
            return np.zeros_like(t)
        return self.kappa * sigma * np.sqrt(self.step_s * t**3 / 3.0)

"""The planners by name: the built-in ones, and any registered by an extension.

The built-in planners are listed here (this module imports them; they import only the
interface of :mod:`.base`), so no planner module imports the registry back.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from .base import Planner
from .clusters import ClusteredPlanner, clusters
from .idm import IdmPlanner
from .inferring import InferringPlanner
from .mpc.joint_planner import JointTreeMpcPlanner
from .mpc.planner import TreeMpcPlanner
from .mpc.variants import CONFIGS, DESCRIPTIONS
from .safety_layer import SafetyLayer

if TYPE_CHECKING:
    from ..scenario import Scenario

PlannerFactory = Callable[["Scenario"], Planner]


def _tree_planner(name: str) -> PlannerFactory:
    config = CONFIGS[name]

    def make(scenario: Scenario) -> Planner:
        if scenario.n_humans > 1:  # the joint tree over several deciding HVs
            return JointTreeMpcPlanner(scenario, config)
        return TreeMpcPlanner(scenario, config)

    return make


_REGISTRY: dict[str, PlannerFactory] = {"idm": IdmPlanner}
_DESCRIPTIONS: dict[str, str] = {
    "idm": "IDM car following with a yield rule at the conflict (non-MPC baseline)"
}
for _name in CONFIGS:
    _REGISTRY[_name] = _tree_planner(_name)
    _DESCRIPTIONS[_name] = DESCRIPTIONS[_name]


def register_planner(name: str, description: str) -> Callable[[PlannerFactory], PlannerFactory]:
    """Register a planner factory under ``name`` (``--planner NAME``)."""

    def decorate(factory: PlannerFactory) -> PlannerFactory:
        if name in _REGISTRY:
            raise ValueError(f"planner '{name}' registered twice")
        _REGISTRY[name] = factory
        _DESCRIPTIONS[name] = description
        return factory

    return decorate


def planner_names() -> dict[str, str]:
    """Registered planners and their one-line descriptions."""
    return dict(_DESCRIPTIONS)


def make_planner(name: str, scenario: Scenario) -> Planner:
    """Build the planner ``name`` for a scenario.

    Raises:
        KeyError: unknown name (the message lists the known ones).
    """
    if name not in _REGISTRY:
        known = ", ".join(sorted(_REGISTRY))
        raise KeyError(f"unknown planner '{name}' (known: {known})")
    if any(h.settings.from_sumo_traffic for h in scenario.humans) and len(clusters(scenario)) > 1:
        # places of SUMO's traffic at junctions far apart: one planner per junction's
        return ClusteredPlanner(scenario, lambda part: make_planner(name, part))  # type: ignore[return-value]
    planner = _REGISTRY[name](scenario)
    settings = scenario.settings.planner
    labelless = {h.index for h in scenario.simulated.humans if h.settings.sumo_driven}
    if settings.observation == "inferred" and scenario.humans:
        planner = InferringPlanner(planner, scenario)  # labels from the HVs' motion
    elif labelless:  # SUMO drives them: the world has no label to hand over
        planner = InferringPlanner(planner, scenario, only=labelless)
    if settings.safety_layer and scenario.humans and scenario.conflict_kind.needs_human:
        planner = SafetyLayer(planner, scenario)  # the merge's rules, the crossing's
    return planner

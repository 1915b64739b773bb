"""Conflict kinds, one module each, registered by their ``decision.kind`` tag.

A kind owns its decision's schema, how it finds its conflict on the network, the world's
decision, the policies of its branches, its nominal branch and one declarative safety
rule (:mod:`.safety`) from which the NLP rows, the pruning bounds, the closed-loop gap
and the benchmark's rows are derived. Adding a kind is one module registered here.
"""

from __future__ import annotations

from .base import ConflictKind, PairGeometry, RouteConflict
from .crossing import CrossingKind
from .light import LightKind
from .merge import MergeKind
from .safety import AHEAD, BEHIND, NO_ORDER, YieldRule

_KINDS: dict[str, ConflictKind] = {}


def register_kind(kind: ConflictKind) -> ConflictKind:
    """Add a kind to the registry under its ``name`` (the ``decision.kind`` tag)."""
    if kind.name in _KINDS:
        raise ValueError(f"conflict kind '{kind.name}' is registered twice")
    _KINDS[kind.name] = kind
    return kind


def conflict_kind(name: str) -> ConflictKind:
    """The registered kind of a ``decision.kind`` tag."""
    try:
        return _KINDS[name]
    except KeyError:
        raise ValueError(f"unknown conflict kind '{name}' (known: {sorted(_KINDS)})") from None


def kind_names() -> tuple[str, ...]:
    """The registered tags, in registration order."""
    return tuple(_KINDS)


def decision_schemas() -> tuple[type, ...]:
    """The registered kinds' decision schemas (the scenario's discriminated union)."""
    return tuple(kind.decision for kind in _KINDS.values())


for _kind in (MergeKind(), CrossingKind(), LightKind()):
    register_kind(_kind)

__all__ = [
    "AHEAD",
    "BEHIND",
    "NO_ORDER",
    "ConflictKind",
    "PairGeometry",
    "RouteConflict",
    "YieldRule",
    "conflict_kind",
    "decision_schemas",
    "kind_names",
    "register_kind",
]

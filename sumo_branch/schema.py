"""The building blocks of the settings files: base model, constrained numbers, errors.

Shared by :mod:`sumo_branch.scenario` and the conflict kinds (:mod:`sumo_branch.kinds`),
which own their decision's schema.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

#: Probabilities must sum to 1 within this.
PROBABILITY_TOLERANCE = 1e-6


class ScenarioError(ValueError):
    """A scenario file that cannot be used: names the file, the field and the reason."""

    def __init__(self, file: Path | str, field: str | None, reason: str) -> None:
        self.file = str(file)
        self.field = field
        self.reason = reason
        where = f"{self.file}: {field}: " if field else f"{self.file}: "
        super().__init__(where + reason)


class Settings(BaseModel):
    """A frozen settings table: unknown keys are errors."""

    model_config = ConfigDict(extra="forbid", frozen=True)


PositiveFloat = Annotated[float, Field(gt=0.0)]
NonNegativeFloat = Annotated[float, Field(ge=0.0)]
Probability = Annotated[float, Field(ge=0.0, le=1.0)]


def check_probabilities(probabilities: Mapping[str, float], field: str) -> None:
    """Raise ``ValueError`` unless the probabilities sum to 1.

    Args:
        probabilities: by name.
        field: the settings key, for the message.
    """
    total = sum(probabilities.values())
    if not math.isclose(total, 1.0, abs_tol=PROBABILITY_TOLERANCE):
        raise ValueError(f"{field}: probabilities sum to {total:g}, not 1")

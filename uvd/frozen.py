"""The base of every config section: unknown keys are errors, values are immutable."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Frozen(BaseModel):
    """Strict, frozen, no extra keys."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

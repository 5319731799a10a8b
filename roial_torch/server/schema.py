"""The request and response bodies of the HTTP API (pydantic models; the OpenAPI schema's)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt, field_validator

from roial_torch.checks import is_integer

__all__ = [
    "Answer", "AnswerResult", "Category", "Error", "Parameter", "Progress", "Status", "SuggestionOut", "TrialOut",
]


class Answer(BaseModel):
    """The participant's answers to one trial (``POST /api/trials``)."""

    model_config = ConfigDict(extra="forbid")

    trial_index: StrictInt = Field(ge=0, description="The trial answered, from 0: the suggestion's trial_index.")
    label: int | str | None = Field(
        description="Label 0..r-1 (0 is the worst category), a category name, or null (declined).",
    )
    preference: Literal["better", "worse"] | None = Field(
        default=None,
        description="This action compared with the previous trial's: 'better', 'worse', or null (declined; "
        "always null when the suggestion's ask_preference is false).",
    )

    @field_validator("label", mode="before")
    @classmethod
    def _label_type(cls, value: Any) -> Any:
        # before pydantic's own checks: one message naming what a label is, not one per type
        if value is None or isinstance(value, str) or is_integer(value):
            return value
        raise ValueError(f"must be an integer 0..r-1, a category name or null (declined), got {value!r}")


class Error(BaseModel):
    """Every error: one line saying what is wrong (and, for a field, which)."""

    error: str


class TrialOut(BaseModel):
    """A recorded trial (the layout of ``roial export --json``)."""

    index: int
    phase: Literal["training", "validation"]
    action: dict[str, float] = Field(description="Parameter name -> value, in the parameter's units.")
    label: int | None
    label_name: str | None
    preference: Literal["better", "worse"] | None
    timestamp: str
    suggestion: dict[str, Any] | None = Field(description="The metadata of the suggestion that proposed it.")


class AnswerResult(BaseModel):
    """The answer as recorded (committed to the study file before this is sent)."""

    created: bool = Field(description="True when this request recorded it, false when the same answer was already "
                                      "recorded (nothing added).")
    trial: TrialOut


class SuggestionOut(BaseModel):
    """The pending suggestion, exactly as the study records it (recorded before it is sent)."""

    trial_index: int
    total_trials: int
    action: dict[str, float] = Field(description="Parameter name -> value, in the parameter's units.")
    values: list[float] = Field(description="The same values in the order of the parameters of /api/status.")
    phase: Literal["training", "validation"]
    ask_preference: bool = Field(description="Whether to ask the participant to compare it with the previous action.")
    previous_action: dict[str, float] | None
    kind: str = Field(description="'random', 'acquisition' or 'validation'.")
    acquisition: str | None
    roi_fallback: bool
    resumed: bool = Field(description="True when an earlier run recorded it (it is shown again, unchanged).")
    timestamp: str | None


class Category(BaseModel):
    label: int
    name: str
    description: str


class Parameter(BaseModel):
    name: str
    units: str
    lower: float
    upper: float


class Progress(BaseModel):
    done: int
    total: int


class Status(BaseModel):
    """Progress of the study, its categories and parameters, and the last model summary."""

    name: str
    num_trials: int
    total_trials: int
    phase: Literal["training", "validation", "complete"]
    finished: bool
    training: Progress
    validation: Progress
    category_names: list[str]
    categories: list[Category]
    parameters: list[Parameter]
    model: dict[str, Any] | None = Field(
        description="What roial status shows of the model after the last trial (ROI size, predicted labels, the "
        "validation table), once recorded; null until then.",
    )

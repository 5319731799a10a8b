"""The request and response bodies of the HTTP API (pydantic models; the OpenAPI schema's)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt, field_validator

from roial_torch.checks import is_integer, is_number

__all__ = [
    "Answer", "AnswerResult", "Axis", "Category", "Error", "Landscape", "Parameter", "Progress", "SliceAction",
    "Status", "SuggestionOut", "TriedAction", "TrialOut",
]


class Answer(BaseModel):
    """The participant's answers to one trial (POST /api/trials)."""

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
        if is_number(value, finite=True) and float(value).is_integer():
            return int(value)  # 2.0 is label 2, as the library's one answer parser takes it (parse_answer)
        raise ValueError(f"must be an integer 0..r-1, a category name or null (declined), got {value!r}")


class Error(BaseModel):
    """Every error: one line saying what is wrong (and, for a field, which)."""

    error: str


class TrialOut(BaseModel):
    """A recorded trial (the layout of roial export --json)."""

    index: int = Field(description="The trial, from 0 (the suggestion's trial_index).")
    trial_number: int = Field(description="The trial, from 1, as roial run and roial status show it.")
    phase: Literal["training", "validation"]
    action: dict[str, float] = Field(description="Parameter name -> value, in the parameter's units.")
    label: int | None = Field(description="Label 0..r-1 (0 is the worst category), or null (declined).")
    label_name: str | None = Field(description="The label's category name, or null.")
    preference: Literal["better", "worse"] | None = Field(
        description="Compared with the previous trial's action, or null (declined or not asked).")
    timestamp: str = Field(description="When the answer was recorded (UTC, ISO 8601).")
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
    hyperparameters: dict[str, Any] | None = Field(
        default=None,
        description="The hyperparameters the served model uses (the page and the landscape show them), once the "
        "model summary after the last trial is recorded (null until then): policy, mode, source ('refresh': the "
        "policy's last refresh, 'refit', 'preset': nothing learned yet), after_trial (training trials they were "
        "fitted on), trial_index (of the last trial they rest on, from 0), learned, values (ordinal_noise, "
        "threshold_gaps, preference_noise, ...; a posterior mixture's medians), intervals (a mixture's 90% "
        "intervals, or null), num_samples, next_refresh (the training-trial count of the next refresh, or null).",
    )


class Axis(BaseModel):
    """One axis of the landscape: a parameter and the values of the grid along it."""

    name: str
    units: str
    values: list[float] = Field(description="The parameter's values along the axis, in its units, ascending.")


class SliceAction(BaseModel):
    """An action drawn on the landscape: its x and y values, and whether it lies on the slice."""

    x: float
    y: float | None = Field(description="Null in a space of one parameter.")
    on_slice: bool = Field(description="Whether each of its other parameters is within slice_tolerance of its "
                                       "range of the cut's value (else the slice does not show its posterior).")


class TriedAction(SliceAction):
    """A recorded trial on the landscape."""

    index: int = Field(description="The trial, from 0.")
    phase: Literal["training", "validation"]
    label: int | None = Field(description="Its label 0..r-1, or null (declined).")


class Landscape(BaseModel):
    """The loop's posterior on a slice through two parameters (GET /api/landscape)."""

    x: Axis = Field(description="The horizontal axis (the columns of mean, std and roi).")
    y: Axis | None = Field(description="The vertical axis (the rows); null in a space of one parameter.")
    cut_at: Literal["pending", "best"] = Field(
        description="The action whose values set every other parameter: the pending suggestion, or the best "
                    "predicted action (the action of highest posterior mean).")
    fixed: dict[str, float] = Field(description="That action: parameter name -> value (x and y included).")
    slice_tolerance: float = Field(description="How far, as a fraction of its range, another parameter of an "
                                               "action may be from the cut's value for the action to be on_slice.")
    mean: list[list[float | None]] = Field(description="Posterior mean of the utility; rows: y values, columns: "
                                                       "x values; null where the pair is not an action.")
    std: list[list[float | None]] = Field(description="Posterior standard deviation, laid out as mean.")
    roi: list[list[bool | None]] = Field(description="Whether each action is in the region of interest "
                                                     "(mean + roi_lambda * std > the first threshold).")
    thresholds: list[float] = Field(description="The model's thresholds b_1 < ... < b_{r-1} between the categories.")
    roi_lambda: float | None = Field(description="The region of interest's lambda (null: no region of interest).")
    num_trials: int = Field(description="Trials the model has observed.")
    tried: list[TriedAction] = Field(description="Every recorded trial, in order.")
    pending: SliceAction | None = Field(description="The pending suggestion (null when nothing is pending).")
    best: SliceAction = Field(description="The best predicted action.")

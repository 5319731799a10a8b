r"""The loop's record of trials, and the model updates they imply.

:class:`TrialHistory` holds the answered trials and maps each tried action to one of the
model's datapoints (a repeated action reuses its datapoint). :meth:`TrialHistory.update_for`
turns one training answer into a :class:`FeedbackUpdate` *without changing anything*, and
:meth:`TrialHistory.commit` records it once the model has accepted it, so a failed model
update leaves the history as it was.

Rules (the paper's Algorithm 1): a declined answer (``None``) adds nothing; validation trials
are recorded and never train the model. The rules of which answers a trial may have (no
preference on the first trial nor between an action and itself, training before validation)
are :mod:`roial_torch.vocabulary`'s trial rules, which the loop applies before it asks for an
update; :meth:`TrialHistory.update_for` refuses a preference that would compare a datapoint
with itself rather than drop it.
"""

from __future__ import annotations

import torch
from torch import Tensor

from roial_torch.models.setup import FeedbackUpdate, ModelSetup
from roial_torch.spaces import ActionSpace
from roial_torch.vocabulary import Preference, Trial

__all__ = ["FeedbackUpdate", "ModelSetup", "TrialHistory"]


class TrialHistory:
    """Answered trials and the model's datapoints.

    Args:
        space: The action space.
        dtype: Floating dtype of the unit-cube coordinates.
    """

    def __init__(self, space: ActionSpace, dtype: torch.dtype = torch.float64) -> None:
        self.space = space
        self.dtype = dtype
        self.trials: list[Trial] = []
        self.datapoints: list[Tensor] = []  # unit-cube rows
        self._finite_index: dict[int, int] = {}  # space index -> datapoint
        self._unit_candidates: Tensor | None = None

    @property
    def unit_candidates(self) -> Tensor | None:
        """``N x d`` every action of a finite space on the unit cube (``None`` for a box).

        Listed on first use and kept; a trial never needs it when the space is larger than
        its candidate block (see :meth:`unit_candidates_at`).
        """
        if self._unit_candidates is None and self.space.is_finite:
            self._unit_candidates = self.space.normalize(self.space.candidates()).to(self.dtype)
        return self._unit_candidates

    def unit_candidates_at(self, index: Tensor) -> Tensor:
        """``k x d`` unit-cube coordinates of the actions with ``k`` indices of a finite space:
        ``unit_candidates[index]`` value for value, without listing the others."""
        if self._unit_candidates is not None:
            return self._unit_candidates[index]
        return self.space.normalize(self.space.candidates_at(index)).to(self.dtype)

    @property
    def num_trials(self) -> int:
        return len(self.trials)

    @property
    def num_training_trials(self) -> int:
        return sum(t.phase == "training" for t in self.trials)

    def sampled_indices(self) -> Tensor:
        """Sorted indices (into a finite space's candidates) of the actions tried in training."""
        return torch.tensor(sorted(self._finite_index), dtype=torch.long)

    def datapoint_tensor(self) -> Tensor | None:
        """``n x d`` unit-cube datapoints, or ``None`` before the first."""
        return torch.stack(self.datapoints) if self.datapoints else None

    def previous_unit(self) -> Tensor | None:
        """The last trial's datapoint (unit cube), ``None`` on the first trial or after validation."""
        if not self.trials or self.trials[-1].datapoint is None:
            return None
        return self.datapoints[self.trials[-1].datapoint]

    def locate(self, action) -> tuple[Tensor, Tensor, int | None]:
        """``(x, u, index)``: the action in user units (snapped to a finite space's candidate),
        its unit-cube coordinates and its index in a finite space (else ``None``).

        Raises:
            ValueError: naming what is wrong (shape, non-finite, not in the space).
        """
        space = self.space
        x = space._as_tensor(action).to(self.dtype)
        if x.ndim != 1:
            raise ValueError(f"action must be a single action of {space.dim} values, got shape {tuple(x.shape)}.")
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"action must be finite, got {x.tolist()}.")
        if space.is_finite:
            idx = int(space.index(x))
            at = torch.tensor([idx])
            return space.candidates_at(at)[0].to(self.dtype), self.unit_candidates_at(at)[0], idx
        if not space.contains(x):
            raise ValueError(f"action ({space.format(x)}) is outside the space.")
        return x, space.normalize(x).to(self.dtype), None

    def _datapoint_of(self, u: Tensor, idx: int | None) -> int | None:
        if idx is not None:
            return self._finite_index.get(idx)
        for j, p in enumerate(self.datapoints):
            if torch.equal(p, u):
                return j
        return None

    def update_for(
        self, u: Tensor, idx: int | None, label: int | None, preference: Preference | None
    ) -> FeedbackUpdate:
        """The :class:`FeedbackUpdate` of a training answer (nothing is recorded yet)."""
        j = self._datapoint_of(u, idx)
        new_point = u if j is None else None
        if j is None:
            j = len(self.datapoints)
        comps: list[list[int]] = []
        if preference is not None:
            pj = self.trials[-1].datapoint
            if pj is None:
                raise ValueError("the previous trial is not a training trial; no preference can be recorded.")
            if pj == j:  # its likelihood g(0) is constant: it would say nothing
                raise ValueError(
                    f"trial {self.num_trials} has the datapoint of the previous trial: no preference can be given."
                )
            comps.append([j, pj] if preference == "better" else [pj, j])
        labelled = [] if label is None else [j]
        return FeedbackUpdate(j, new_point, labelled, [] if label is None else [label], comps)

    def commit(self, trial: Trial, update: FeedbackUpdate | None = None, idx: int | None = None) -> Trial:
        """Record ``trial`` (and the datapoint a training ``update`` created)."""
        if update is not None and update.new_point is not None:
            self.datapoints.append(update.new_point)
            if idx is not None:
                self._finite_index[idx] = update.datapoint
        self.trials.append(trial)
        return trial

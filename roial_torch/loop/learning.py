r"""How the loop runs a :class:`~roial_torch.presets.HyperparameterPolicy`: :class:`HyperparameterLearner`.

The loop holds the **query model** (fixed hyperparameters, or learned ones with
``queries="learned"``) and asks the learner for the **prediction model**, the model the user
sees. A refresh is due after the training trials the policy names; it is *computed lazily*,
when a learned model is next needed: never in the ``observe`` of the answer that made it due.
(With ``queries="learned"`` a replay, which observes one stored answer after another without
asking for suggestions, runs a due refit in the next ``observe``, before that answer's update.)

Determinism: with ``queries="fixed"`` the refresh due after ``n`` training trials uses the query
model as it was after trial ``n`` (kept by reference: models are not changed by new answers,
:meth:`~roial_torch.models.OrdinalPreferenceGP.condition_on_feedback` returns a new one) and
starts from the preset's values, and a posterior's draws use a generator seeded from
``(seed, "hyperparameters", n)``. So a refresh depends on the first ``n`` answers alone: a
replayed or resumed study reproduces it, whenever it is computed, and a refresh superseded
before anyone asked for it (a later one is due) is never computed. With ``queries="learned"``
the query model is refitted in place, warm-started from its previous fit, in trial order (a
:class:`~roial_torch.presets.RefitPolicy`'s semantics) under ``mode="map"``; under
``mode="posterior"`` the queries take the prediction model itself (:attr:`HyperparameterLearner.mixture_queries`:
the acquisitions choose on the mixture), computed as for fixed queries.

Between refreshes the prediction model follows new answers by
:meth:`~roial_torch.models.OrdinalPreferenceGP.condition_on_feedback` of the last one
(warm-started, every member of a mixture from its own MAP), not rebuilt from the query model.

A failed refresh (``ModelFittingError``, or a linear-algebra failure of the posterior) is
recorded in :attr:`HyperparameterLearner.refreshes`, warned about, and the previous values
stay in force.

**The values in force.** What the user's model holds is one record, :class:`ValuesInForce`
(:meth:`ROIAL.hyperparameters_in_force <roial_torch.loop.ROIAL.hyperparameters_in_force>`):
the policy, where the values come from (the last refresh, a manual refit, or the preset), the
trial they were fitted at, the values themselves, and the model on the answers they were fitted
on (with a posterior's samples). :func:`~roial_torch.mlls.noise_report`, ``roial status``, the
server's ``/api/status`` and its page all read it, so they show the values the model uses; a
fresh fit on every answer is a separate, named request (``noise_report(loop, refit=True)``).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import torch
from linear_operator.utils.errors import NotPSDError

from roial_torch.hyperparameters import plain_values, raw_values, with_raw_values
from roial_torch.loop.seeds import generator as seeded_generator
from roial_torch.presets import HyperparameterPolicy, describe_values_in_force

__all__ = ["HyperparameterLearner", "ValuesInForce", "plain_values"]

_FAILURES = (torch.linalg.LinAlgError, NotPSDError)


def _extended(model: Any, old: Any, new: Any) -> Any:
    """``model`` (made for the query model ``old``) conditioned on what ``new`` has beyond ``old``'s
    answers, or ``None`` when ``new`` does not extend them (then the model is rebuilt)."""
    n0, n_o, m = old.num_datapoints, old.ordinal_indices.numel(), old.comparisons.shape[0]
    extends = (
        new.num_datapoints >= n0 and new.ordinal_indices.numel() >= n_o and new.comparisons.shape[0] >= m
        and torch.equal(new.datapoints[:n0], old.datapoints)
        and torch.equal(new.ordinal_indices[:n_o], old.ordinal_indices)
        and torch.equal(new.ordinal_labels[:n_o], old.ordinal_labels)
        and torch.equal(new.comparisons[:m], old.comparisons)
    )
    if not extends:
        return None
    return model.condition_on_feedback(
        new.datapoints[n0:] if new.num_datapoints > n0 else None,
        new.ordinal_indices[n_o:], new.ordinal_labels[n_o:], new.comparisons[m:],
    ).eval()


@dataclass(frozen=True)
class ValuesInForce:
    """The hyperparameters of the model the user sees, and where they come from.

    Attributes:
        policy: The policy's name (:attr:`HyperparameterPolicy.name <roial_torch.presets.HyperparameterPolicy.name>`).
        mode: ``"fixed"``, ``"map"`` or ``"posterior"``.
        queries: ``"fixed"`` or ``"learned"``.
        source: ``"refresh"`` (the policy's last refresh), ``"refit"`` (the last
            :meth:`ROIAL.refit <roial_torch.loop.ROIAL.refit>`) or ``"preset"`` (nothing learned:
            the preset's values).
        after_trial: Training trials the values were fitted on (``None`` for the preset's).
        trial_index: Index (from 0) of the last trial whose answer they rest on (``None``).
        learned: The hyperparameters the source learned (empty for the preset's).
        values: The values in plain units (``ordinal_noise``, ``thresholds``, ``threshold_gaps``,
            ``preference_noise``, ``utility_noise``, ``lengthscales`` on the unit cube,
            ``outputscale``); for a posterior mixture the members' medians of the learned ones.
        intervals: For a posterior mixture, name -> ``[[5%, 95%], ...]`` of its members (the
            learned names); ``None`` otherwise.
        next_refresh: The training-trial count after which the policy's next refresh is due
            (``None`` for a policy that learns nothing).
        model: The :class:`~roial_torch.models.OrdinalPreferenceGP` on the answers the values were
            fitted on, holding them (for the preset's values, the query model on every answer).
        samples: For a posterior mixture, its
            :class:`~roial_torch.mlls.hyperparameter_posterior.HyperparameterSamples`, one per
            member; else ``None``.
    """

    policy: str
    mode: str
    queries: str
    source: str
    after_trial: int | None
    trial_index: int | None
    learned: tuple[str, ...]
    values: dict[str, Any]
    intervals: dict[str, list[list[float]]] | None = None
    next_refresh: int | None = None
    model: Any = field(default=None, repr=False, compare=False)
    samples: Any = field(default=None, repr=False, compare=False)

    @property
    def num_samples(self) -> int | None:
        """The mixture's members (``None`` unless the values are a posterior's)."""
        return None if self.samples is None else self.samples.num_samples

    def to_dict(self) -> dict[str, Any]:
        """Plain numbers (JSON-serialisable), without the model and the samples: what ``roial
        status`` records and ``/api/status`` serves."""
        return {"policy": self.policy, "mode": self.mode, "queries": self.queries, "source": self.source,
                "after_trial": self.after_trial, "trial_index": self.trial_index, "learned": list(self.learned),
                "values": self.values, "intervals": self.intervals, "num_samples": self.num_samples,
                "next_refresh": self.next_refresh, **self._model_average()}

    def _model_average(self) -> dict[str, float]:
        """``{"fixed_probability": P}`` for a model average (``fixed_or_learned``): the posterior
        probability that the preset's values of those names are kept; else ``{}``."""
        p = None if self.samples is None else self.samples.diagnostics.get("fixed_probability")
        return {} if p is None else {"fixed_probability": float(p)}

    def describe(self) -> str:
        """One line: ``"policy map: c_o 0.0915, c_p 0.012, gaps 1.04 / 0.281 / 0.343 (MAP, fitted on
        the answers up to trial #20)"`` (:func:`~roial_torch.presets.describe_values_in_force`)."""
        return describe_values_in_force(self.to_dict())


class HyperparameterLearner:
    """The learned hyperparameters of one loop, refreshed as its policy says.

    Args:
        policy: The policy.
        seed: The loop's seed (the posterior's draws derive from it).

    Attributes:
        refreshes: One entry per computed refresh: ``after_trial`` (training trials it used),
            ``mode``, ``seconds``, and ``values`` (the learned values in plain units; for a
            posterior, their medians and 5 % / 95 % quantiles) or ``failed`` (the message).
    """

    def __init__(self, policy: HyperparameterPolicy, seed: int) -> None:
        self.policy, self.seed = policy, seed
        self.refreshes: list[dict[str, Any]] = []
        self._due: tuple[int, Any, int] | None = None  # (training trials, query model then, trial index)
        self._fit: tuple[int, Any] | None = None  # (training trials, raw values or samples)
        self._fitted_on: Any = None  # the model the last computed refresh fitted (its answers, the values before)
        self._cache: tuple[Any, Any] | None = None  # (query model, prediction model)

    # ------------------------------------------------------------------ scheduling
    def note(self, num_training_trials: int, query_model: Any, *, trial_index: int) -> None:
        """Record a training trial (the query model after it, and the trial's index); a due
        refresh is only marked."""
        if self.policy.due(num_training_trials):
            self._due = (num_training_trials, query_model, trial_index)

    def invalidate(self) -> None:
        """Forget the cached prediction model (after an in-place change of the query model)."""
        self._cache = None

    @property
    def pending(self) -> bool:
        """Whether a refresh is due and not yet computed."""
        return self._due is not None

    @property
    def mixture_queries(self) -> bool:
        """Whether the queries take the prediction model (``queries="learned"``, ``mode="posterior"``)."""
        return self.policy.queries == "learned" and self.policy.mode == "posterior"

    def refresh_query_model(self, model: Any) -> bool:
        """With ``queries="learned"`` and ``mode="map"``: run a due refresh on the query model in
        place (trial order, warm-started). Returns whether one ran."""
        if self.policy.queries != "learned" or self.policy.mode != "map" or self._due is None:
            return False
        n, _, index = self._due
        self._due = None
        self._cache = None
        self._run(n, index, lambda: self._fit_map(model, in_place=True), model)
        return True

    # ------------------------------------------------------------------ the prediction model
    def prediction_model(self, query_model: Any) -> Any:
        """The model the user sees for the current answers (the query model when nothing is
        learned yet, or when the queries are refitted in place)."""
        learned_in_place = self.policy.queries == "learned" and self.policy.mode == "map"
        if query_model is None or not self.policy.learns or learned_in_place:
            return query_model
        if self._due is not None:
            n, snapshot, index = self._due
            self._due = None
            self._cache = None
            if self.policy.mode == "map":
                self._run(n, index, lambda: self._fit_map(snapshot, in_place=False), snapshot)
            else:
                self._run(n, index, lambda: self._sample(snapshot, n), snapshot)
        if self._fit is None:
            return query_model
        if self._cache is not None and self._cache[0] is query_model:
            return self._cache[1]
        model = None if self._cache is None else _extended(self._cache[1], self._cache[0], query_model)
        if model is None:
            _, fit = self._fit
            if self.policy.mode == "map":
                model = with_raw_values(query_model, fit)
            else:
                from roial_torch.models.fully_bayesian import load_hyperparameter_samples

                model = load_hyperparameter_samples(query_model, fit)
        self._cache = (query_model, model)
        return model

    # ------------------------------------------------------------------ refreshes
    def _run(self, n: int, trial_index: int, compute: Any, model: Any) -> None:
        from botorch.exceptions.errors import ModelFittingError

        start = time.perf_counter()
        entry: dict[str, Any] = {"after_trial": n, "trial_index": trial_index, "mode": self.policy.mode}
        try:
            fit, values = compute()
        except (ModelFittingError, *_FAILURES) as err:
            entry.update(failed=str(err), seconds=time.perf_counter() - start)
            self.refreshes.append(entry)
            warnings.warn(
                f"Hyperparameter refit after trial {trial_index + 1} failed; keeping the previous "
                f"hyperparameters. {err}",
                RuntimeWarning, stacklevel=4,
            )
            return
        entry.update(values=values, seconds=time.perf_counter() - start)
        self.refreshes.append(entry)
        self._fit = (n, fit)
        self._fitted_on = model

    def _fit_map(self, model: Any, *, in_place: bool) -> tuple[Any, dict[str, Any]]:
        from roial_torch import mlls

        target = model if in_place else model._copy()
        values = mlls.fit_hyperparameters(target, learn=self.policy.names, **self.policy.fit_options)
        return raw_values(target, self.policy.names), values

    def _sample(self, model: Any, n: int) -> tuple[Any, dict[str, Any]]:
        from roial_torch.mlls.hyperparameter_posterior import sample_hyperparameters, sample_model_average

        generator = seeded_generator(self.seed, "hyperparameters", n)
        if self.policy.fixed_or_learned:
            samples = sample_model_average(
                model, self.policy.num_samples, fixed_or_learned=self.policy.fixed_or_learned,
                names=self.policy.names, method=self.policy.method, generator=generator,
            )
        else:
            samples = sample_hyperparameters(
                model, self.policy.num_samples, method=self.policy.method, names=self.policy.names,
                generator=generator,
            )
        q = torch.tensor([0.05, 0.5, 0.95], dtype=torch.float64)
        summary = {
            name: {"median": torch.quantile(v.double(), 0.5, dim=0).tolist(),
                   "interval": torch.quantile(v.double(), q[[0, 2]], dim=0).T.tolist()}
            for name, v in samples.values.items()
        }
        if "fixed_probability" in samples.diagnostics:  # the model average's weight of the preset's values
            summary["fixed_probability"] = samples.diagnostics["fixed_probability"]
        return samples, summary

    # ------------------------------------------------------------------ the values in force
    def fitted(self) -> tuple[Any, Any] | None:
        """``(model, fit)`` of the last computed refresh: the model on its answers holding the
        values it fitted (an :class:`~roial_torch.models.OrdinalPreferenceGP`), and for a posterior
        its :class:`~roial_torch.mlls.hyperparameter_posterior.HyperparameterSamples` (``None`` for
        a MAP); ``None`` before any. Does not compute a due refresh."""
        if self._fit is None:
            return None
        _, fit = self._fit
        if self.policy.mode == "posterior":
            return self._fitted_on, fit
        return with_raw_values(self._fitted_on, fit), None

    # ------------------------------------------------------------------ report
    def report(self) -> dict[str, Any]:
        """The policy, what its refreshes cost, and the last refresh (JSON-serialisable)."""
        done = [r for r in self.refreshes if "failed" not in r]
        return {
            "policy": self.policy.name,
            "mode": self.policy.mode,
            "queries": self.policy.queries,
            "learn": list(self.policy.names) if self.policy.learns else [],
            "refreshes": len(self.refreshes),
            "failed": len(self.refreshes) - len(done),
            "seconds": sum(r["seconds"] for r in self.refreshes),
            "pending": self.pending,
            "last": done[-1] if done else None,
        }

"""The loop runs a refit policy, and a scheduled refit swallows fitting failures only."""

from __future__ import annotations

import pytest

from roial_torch.loop import ROIAL, RefitPolicy
from roial_torch.presets import RefitPolicy as SettingsRefitPolicy
from roial_torch.spaces import unit_grid


def _answer(loop, n):
    for k in range(n):
        s = loop.suggest()
        loop.observe(s.action, ordinal=k % 5, preference="better" if s.ask_preference else None)


def test_the_loop_passes_the_policy_to_fit_hyperparameters(monkeypatch):
    import roial_torch.mlls as mlls

    calls = []

    def record(model, **kwargs):
        calls.append(kwargs)
        return {"ordinal_noise": 0.1}

    monkeypatch.setattr(mlls, "fit_hyperparameters", record)
    assert RefitPolicy is SettingsRefitPolicy  # one policy value, importable from the loop
    policy = RefitPolicy(every=2, learn=("ordinal_noise",), fit_options={"max_attempts": 2})
    loop = ROIAL(unit_grid(2, 6), seed=1, refit=policy)
    _answer(loop, 4)
    # the refit due after trial 2 ran at the next suggestion; the one due after trial 4 waits
    # until the model is next needed (never inside observe)
    assert calls == [{"learn": ("ordinal_noise",), "max_attempts": 2}]
    assert [e["after_trial"] for e in loop.refits] == [1, 3] and loop.refits[0]["values"] == {"ordinal_noise": 0.1}
    assert calls == [{"learn": ("ordinal_noise",), "max_attempts": 2}] * 2


@pytest.mark.parametrize("error", [TypeError("a bug"), AttributeError("a bug"), RuntimeError("a bug")])
def test_a_scheduled_refit_lets_errors_that_are_not_fit_failures_through(monkeypatch, error):
    import roial_torch.mlls as mlls

    def broken(model, **kwargs):
        raise error

    monkeypatch.setattr(mlls, "fit_hyperparameters", broken)
    loop = ROIAL(unit_grid(2, 6), seed=1, refit=RefitPolicy(every=2))
    _answer(loop, 2)  # the answers are recorded; the refit runs when the model is next needed
    assert loop.num_trials == 2
    with pytest.raises(type(error), match="a bug"):
        loop.suggest()

"""Every loop survives ``pickle`` and ``torch.save`` and continues exactly as the original would.

Whatever its acquisition (each built-in name, a BoTorch class with options) and whatever it
learns (``"map"``, ``"posterior"``): the copy suggests the same actions and predicts the same
utilities as the original over the next trials, also when the copy is made with a refresh due
and not yet computed.
"""

from __future__ import annotations

import io
import pickle

import pytest
import torch
from botorch.acquisition import UpperConfidenceBound

from roial_torch.loop import ROIAL
from roial_torch.spaces import unit_grid
from roial_torch.vocabulary import ACQUISITION_NAMES

SPACE = unit_grid(2, 6)
ACQUISITIONS = [(name, {"acquisition": name}) for name in ACQUISITION_NAMES] + [
    ("UpperConfidenceBound-beta-2", {"acquisition": UpperConfidenceBound, "acquisition_options": {"beta": 2.0}}),
]


def _answer(x: torch.Tensor, previous: torch.Tensor | None) -> tuple[int, str | None]:
    """A participant without noise: the label of a fixed utility, the better of the two actions."""

    def utility(a: torch.Tensor) -> float:
        return float(torch.sin(3.0 * a[0]) + torch.cos(2.0 * a[1]))

    label = min(int((utility(x) + 1.0) * 2.0), 4) if utility(x) > -1.0 else 0
    if previous is None or torch.equal(previous, x):
        return label, None
    return label, "better" if utility(x) > utility(previous) else "worse"


def _trials(loop: ROIAL, n: int) -> list[tuple[tuple[float, ...], torch.Tensor]]:
    """Run ``n`` trials; each trial's suggested action and the predicted mean at every action after it."""
    out = []
    X = SPACE.candidates()
    for _ in range(n):
        s = loop.suggest()
        previous = loop.trials[-1].as_tensor() if loop.trials else None
        label, preference = _answer(s.as_tensor(), previous)
        loop.observe(s.action, ordinal=label, preference=preference, trial_index=s.trial_index)
        out.append((s.action, loop.predict(X)[0]))
    return out


def _pickled(loop: ROIAL) -> ROIAL:
    return pickle.loads(pickle.dumps(loop))


def _torch_saved(loop: ROIAL) -> ROIAL:
    buffer = io.BytesIO()
    torch.save(loop, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=False)


@pytest.mark.parametrize("policy", ["map", "posterior"])
@pytest.mark.parametrize("name, kwargs", ACQUISITIONS, ids=[a[0] for a in ACQUISITIONS])
def test_a_loop_pickles_and_continues_identically(name, kwargs, policy):
    loop = ROIAL(SPACE, seed=0, hyperparameters=policy, **kwargs)
    for _ in range(10):  # the suggestions use the query model: the refresh due after trial 10 stays pending
        s = loop.suggest()
        previous = loop.trials[-1].as_tensor() if loop.trials else None
        loop.observe(s.action, *_answer(s.as_tensor(), previous), trial_index=s.trial_index)
    assert loop._learner.pending
    copies = [_pickled(loop), _torch_saved(loop)]
    assert all(c.hyperparameter_report()["pending"] for c in copies)
    expected = _trials(loop, 2)
    assert loop.hyperparameter_report()["refreshes"] == 1
    for copy in copies:
        got = _trials(copy, 2)
        assert [a for a, _ in got] == [a for a, _ in expected]
        for (_, mean), (_, want) in zip(got, expected):
            assert torch.equal(mean, want)
        assert copy.hyperparameter_report()["last"]["values"] == loop.hyperparameter_report()["last"]["values"]
    # and a copy made after the refresh, with its learned model in hand, continues as well
    again = _pickled(loop)
    assert _trials(again, 1)[0][0] == _trials(loop, 1)[0][0]


def test_a_factory_closure_is_the_users_to_make_picklable():
    # the library's factories are module-level; a lambda of the user's is named in the error
    from roial_torch.acquisition import ROIUncertaintySampling

    loop = ROIAL(SPACE, seed=0, acquisition=lambda model, context: ROIUncertaintySampling(model))
    loop.observe(loop.suggest().action, ordinal=2)
    with pytest.raises((AttributeError, pickle.PicklingError), match="lambda"):
        pickle.dumps(loop)

import math
import os

import pytest
import torch

os.environ.setdefault("MPLBACKEND", "Agg")

from roial_torch.likelihoods import Link  # noqa: E402  (after the backend is chosen)
# The suite's matrices are small: one thread avoids BLAS thread hand-off costs that, on a
# loaded 2-core machine, were measured at several milliseconds per 80x80 Cholesky.
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


class CauchyLink(Link):
    """The standard Cauchy CDF, ``g(z) = 1/2 + atan(z)/pi``: a heavy-tailed link that is not
    log-concave in its tails. Only ``log_cdf`` and ``log_sf`` are given (every other method,
    the interval derivatives and the Gaussian expectation included, is ``Link``'s default).

    In log space in both tails: ``g(z) = atan2(1, -z)/pi`` for ``z < 0`` and
    ``1 - g(z) = atan2(1, z)/pi`` for ``z >= 0``; each branch is fed a safe argument so that
    the branch not taken has a finite gradient.
    """

    def log_cdf(self, z):
        neg = z < 0
        one = torch.ones_like(z)
        zn, zp = torch.where(neg, z, -one), torch.where(neg, one, z)
        lower = torch.log(torch.atan2(one, -zn) / math.pi)
        upper = torch.log1p(-torch.atan2(one, zp) / math.pi)
        return torch.where(neg, lower, upper)

    def log_sf(self, z):  # 1 - g(z) = atan2(1, z) / pi, for the default's upper-half intervals
        return torch.log(torch.atan2(torch.ones_like(z), z) / math.pi)


@pytest.fixture
def make_link():
    """``name -> link``: ``"cauchy"`` gives a :class:`CauchyLink`, other names pass through."""
    return lambda name: CauchyLink() if name == "cauchy" else name


#: A small study (one parameter, 11 actions, 3 categories): the session tests' study, and the study
#: of the earlier participants that form the population of the studies in ``earlier_studies``.
POPULATION_STUDY = """
[study]
name = "{name}"
seed = {seed}
training_trials = {training}
validation_trials = {validation}

[space]
type = "grid"

[[space.parameters]]
name = "speed"
lower = 0.5
upper = 1.5
num_values = 11
units = "m/s"

[[categories]]
name = "bad"

[[categories]]
name = "ok"

[[categories]]
name = "good"

[model]
lengthscales = [0.3]
thresholds = [-0.5, 0.5]

[acquisition]
roi_lambda = -0.45
subset_size = "all"
"""


def population_answer(speed: float, participant: int = 0) -> int:
    """The label of a simulated participant of ``earlier_studies``: a landscape they share plus their own tilt."""
    f = math.sin(6 * speed) + 0.3 * participant * (speed - 1.0)
    return 0 if f < -0.3 else (1 if f < 0.5 else 2)


def answer_session(session, trials: int, participant: int = 0) -> None:
    """Answer ``trials`` trials of a :class:`~roial_torch.studies.session.StudySession` with
    :func:`population_answer` (a preference wherever one is asked)."""
    for _ in range(trials):
        t = session.next_trial()
        label, previous = population_answer(t.action[0], participant), session.previous_action
        pref = None
        if t.ask_preference:
            pref = "better" if label >= population_answer(previous[0], participant) else "worse"
        session.answer(label, pref, trial_index=t.trial_index)
    session.flush()


@pytest.fixture(scope="session")
def earlier_studies(tmp_path_factory):
    """A folder (read it, do not change it) with three earlier participants' studies
    ``p0.roial``..``p2.roial`` (6 answered training trials each) and ``new.toml``, a study of 4
    training and 2 validation trials whose ``[population]`` names them."""
    from roial_torch.studies import StudyStore, parse_study_toml
    from roial_torch.studies.session import StudySession

    folder = tmp_path_factory.mktemp("population")
    for k in range(3):
        text = POPULATION_STUDY.format(name=f"participant {k}", seed=k, training=6, validation=0)
        with StudyStore.create(folder / f"p{k}.roial", parse_study_toml(text)) as store:
            answer_session(StudySession(store), 6, participant=k)
    (folder / "new.toml").write_text(
        POPULATION_STUDY.format(name="new participant", seed=7, training=4, validation=2)
        + '\n[population]\nstudies = ["p0.roial", "p1.roial", "p2.roial"]\n', encoding="utf-8")
    return folder


@pytest.fixture(scope="session")
def population_study_text():
    """``(name, seed, training, validation) -> TOML``: the study of :func:`earlier_studies`' participants."""
    return lambda name="x", seed=0, training=2, validation=0: POPULATION_STUDY.format(
        name=name, seed=seed, training=training, validation=validation)


@pytest.fixture(scope="session")
def answer_population_session():
    """:func:`answer_session`: ``(session, trials, participant=0)``, answers as a participant of the population."""
    return answer_session

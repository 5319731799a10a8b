"""Write tests/data/study-592f92d.db: a study as the code at 592f92d stored it.

Run from a checkout of 592f92d: ``PYTHONPATH=<that checkout> python tests/data/make_old_study.py OUT.db``.
The study is the example study file with 6 training and 2 validation trials, 3 answered
trials and the suggestion for the fourth recorded (pending).
"""

import sys

from roial_torch.studies import EXAMPLE_STUDY_TOML, StudyStore, parse_study_toml
from roial_torch.studies.session import StudySession

text = EXAMPLE_STUDY_TOML.replace("training_trials = 30", "training_trials = 6").replace(
    "validation_trials = 10", "validation_trials = 2"
)
with StudyStore.create(sys.argv[1], parse_study_toml(text)) as store:
    session = StudySession(store)
    for i in range(3):
        trial = session.next_trial()
        session.answer(i % 4, ("better" if i % 2 else "worse") if trial.ask_preference else None)
    session.next_trial()

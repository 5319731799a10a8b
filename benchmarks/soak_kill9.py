r"""Kill -9 soak of ``roial run``: no acknowledged answer lost, none duplicated or misattributed.

A driver answers ``roial run`` through a pipe, as a participant would, with answers that are
a fixed function of the trial number, and kills the process with ``SIGKILL`` at random
moments: at a random time after it starts (during start-up, the replay, a prompt), or a few
milliseconds after an answer was sent (during the commit, the model update, the recording of
the next suggestion). After every kill it reads the study and checks:

- **lost**: an answer the run acknowledged ("Recorded trial k") is not in the study;
- **duplicated**: the study holds more trials than trial numbers answered, or a run showed a
  trial number other than the next unanswered one;
- **misattributed**: a stored trial's label, preference or action differs from what was
  answered for that trial and shown with it, or from an uninterrupted reference run with the
  same answers (the determinism promise);
- **resume mismatches**: a resumed run showed another action than the pending suggestion.

When a study is complete the driver starts a new one. Usage::

    python benchmarks/soak_kill9.py --kills 300 --minutes 30        # the full soak (report it)
    python benchmarks/soak_kill9.py --quick                         # a few kills, < 30 s

``tests/studies/test_soak.py`` runs the quick mode.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import selectors
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TOKENS = re.compile(
    r"--- Trial (?P<trial>\d+) of \d+|Try: (?P<try>[^\n]*)\n|(?P<label>Label \[[^\]]*\]: )|(?P<pref>\[n\]one: )"
    r"|Recorded trial (?P<rec>\d+): (?P<what>[^\n]*)\n|(?P<done>Study complete)"
)
PREFERENCE_KEYS = ("b", "w", "n")


def study_text(training: int, validation: int) -> str:
    from roial_torch.studies import EXAMPLE_STUDY_TOML

    return EXAMPLE_STUDY_TOML.replace("training_trials = 30", f"training_trials = {training}").replace(
        "validation_trials = 10", f"validation_trials = {validation}"
    )


def label_of(i: int) -> int:
    return (3 * i + 1) % 4


def preference_key_of(i: int) -> str:
    return PREFERENCE_KEYS[i % 3]


def reference_trials(text: str, directory: Path) -> list[tuple]:
    """``(formatted action, label, preference)`` of every trial of an uninterrupted run."""
    from roial_torch.studies import StudyStore, parse_study_toml
    from roial_torch.studies.session import StudySession

    config = parse_study_toml(text)
    with StudyStore.create(directory / "reference.db", config) as store:
        session = StudySession(store)
        while not session.finished:
            trial = session.next_trial()
            key = preference_key_of(trial.trial_index)
            pref = {"b": "better", "w": "worse", "n": None}[key] if trial.ask_preference else None
            session.answer(label_of(trial.trial_index), pref)
        return [(config.space.format(t.action), t.label, t.preference) for t in store.trials()]


class Run:
    """One ``roial run`` process, driven through its pipes."""

    def __init__(self, db: Path, env: dict) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "roial_torch.cli", "run", str(db)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL, env=env, cwd=REPO,
        )
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.proc.stdout, selectors.EVENT_READ)
        self.buffer, self.pos = "", 0
        self.current: int | None = None
        self.shown: dict[int, str] = {}
        self.first_shown: int | None = None
        self.acknowledged: dict[int, str] = {}
        self.answered: set[int] = set()
        self.done = False
        self.answers_sent = 0

    def _send(self, text: str) -> None:
        try:
            self.proc.stdin.write(text.encode() + b"\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass

    def step(self, timeout: float) -> bool:
        """Read and answer what arrived within ``timeout``; ``False`` once the process is gone."""
        for _ in self.sel.select(timeout):
            data = os.read(self.proc.stdout.fileno(), 65536)
            if not data:
                self.sel.unregister(self.proc.stdout)
                return False
            self.buffer += data.decode("utf-8", errors="replace")
        for m in TOKENS.finditer(self.buffer, self.pos):
            self.pos = m.end()
            if m["trial"]:
                self.current = int(m["trial"]) - 1
                if self.first_shown is None:
                    self.first_shown = self.current
            elif m["try"] is not None:
                self.shown[self.current] = m["try"].strip()
            elif m["label"]:
                self._send(str(label_of(self.current)))
                self.answered.add(self.current)
                self.answers_sent += 1
            elif m["pref"]:
                self._send(preference_key_of(self.current))
                self.answers_sent += 1
            elif m["rec"]:
                self.acknowledged[int(m["rec"]) - 1] = m["what"]
            elif m["done"]:
                self.done = True
        return self.proc.poll() is None or bool(self.sel.get_map())

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()
        self.proc.stdin.close()
        self.proc.stdout.close()


def soak(workdir: Path, *, kills: int, seconds: float, seed: int = 0, training: int = 30, validation: int = 10,
         verbose: bool = False) -> dict:
    """Run the soak in ``workdir``; returns the counts (see the module docstring)."""
    from roial_torch.studies import StudyStore, parse_study_toml

    rng = random.Random(seed)
    text = study_text(training, validation)
    config = parse_study_toml(text)
    space = config.space
    reference = reference_trials(text, workdir)
    env = dict(os.environ, ROIAL_NUM_THREADS="1", PYTHONUNBUFFERED="1", PYTHONPATH=str(REPO))
    counts = dict(kills=0, studies=0, runs=0, trials_recorded=0, acknowledged=0, lost=0, duplicated=0,
                  misattributed=0, resume_mismatches=0, kills_after_answer=0, kills_at_random_time=0, seconds=0.0)
    problems: list[str] = []
    start = time.monotonic()
    db, shown_ever, answered_ever = None, {}, set()
    startup, first_prompt = 3.0, None  # seconds from the start of a run to its first question
    while counts["kills"] < kills and time.monotonic() - start < seconds:
        if db is None:
            counts["studies"] += 1
            db = workdir / f"study-{counts['studies']}.db"
            with StudyStore.create(db, config):
                pass
            shown_ever, answered_ever = {}, set()
        with StudyStore.open(db, writable=False) as store:
            before = store.num_trials
            pending = store.pending_suggestion()
        run = Run(db, env)
        counts["runs"] += 1
        # Half the kills at a random time over the start-up and the first trials (scaled by
        # the start-up time measured so far, which a loaded machine stretches), half a few
        # milliseconds after the 1st to 3rd answer of the run.
        aimed = rng.random() < 0.5
        started = time.monotonic()
        deadline = started + (rng.uniform(0.0, 1.2 * startup + 2.0) if not aimed else 600.0)
        kill_after = rng.randint(1, 3) if aimed else None
        alive = True
        while alive and time.monotonic() < deadline and not run.done:
            alive = run.step(0.01)
            if run.first_shown is not None and first_prompt is None:
                first_prompt = time.monotonic() - started
            if aimed and run.answers_sent >= kill_after and deadline > time.monotonic() + 1:
                deadline = time.monotonic() + rng.uniform(0.0, 0.03)
        if first_prompt is not None:
            startup = 0.8 * startup + 0.2 * first_prompt
        first_prompt = None
        finished = run.done
        if not finished:
            run.kill()
            counts["kills"] += 1
            counts["kills_after_answer" if aimed else "kills_at_random_time"] += 1
        else:
            while run.step(0.05):
                pass
            run.kill()
        shown_ever.update(run.shown)
        answered_ever |= run.answered
        # -- checks
        if run.first_shown is not None:
            if run.first_shown != before:
                counts["duplicated"] += 1
                problems.append(f"{db.name}: a run with {before} trials showed trial {run.first_shown + 1}")
            if pending is not None and run.shown.get(before) not in (None, space.format(pending.action)):
                counts["resume_mismatches"] += 1
                problems.append(f"{db.name}: trial {before + 1} resumed as {run.shown.get(before)}, pending was "
                                f"{space.format(pending.action)}")
        with StudyStore.open(db, writable=False) as store:
            trials = store.trials()
        counts["acknowledged"] += len(run.acknowledged)
        for k in run.acknowledged:
            if k >= len(trials):
                counts["lost"] += 1
                problems.append(f"{db.name}: acknowledged trial {k + 1} is not in the study")
        if len(trials) > len(answered_ever) or len({t.index for t in trials}) != len(trials):
            counts["duplicated"] += 1
            problems.append(f"{db.name}: {len(trials)} trials stored, {len(answered_ever)} answered")
        for t in trials[before:]:
            got = (space.format(t.action), t.label, t.preference)
            if got != reference[t.index] or shown_ever.get(t.index) != got[0]:
                counts["misattributed"] += 1
                problems.append(f"{db.name}: trial {t.index + 1} stored {got}, shown {shown_ever.get(t.index)}, "
                                f"reference {reference[t.index]}")
        counts["trials_recorded"] += len(trials) - before
        if verbose:
            print(f"run {counts['runs']}: {'finished' if finished else 'killed'} "
                  f"({'after answer' if aimed else 'at random time'}), {before} -> {len(trials)} trials",
                  file=sys.stderr)
        if len(trials) == config.total_trials:
            db = None
    counts["seconds"] = round(time.monotonic() - start, 1)
    counts["mean_startup_seconds"] = round(startup, 1)
    counts["problems"] = problems[:20]
    return counts


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--kills", type=int, default=300)
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="3 kills on a 4 + 1 trial study, within 30 s")
    p.add_argument("--verbose", action="store_true")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="roial-soak-") as d:
        if args.quick:
            counts = soak(Path(d), kills=3, seconds=20, seed=args.seed, training=4, validation=1,
                          verbose=args.verbose)
        else:
            counts = soak(Path(d), kills=args.kills, seconds=60 * args.minutes, seed=args.seed, verbose=args.verbose)
    print(json.dumps(counts, indent=2))
    bad = counts["lost"] + counts["duplicated"] + counts["misattributed"] + counts["resume_mismatches"]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

r"""A device's loop driven by ``roial serve``: the recipe for MATLAB, C++, LabVIEW or ROS code.

The device's software needs only HTTP and JSON. In five steps (the same with curl in
``docs/server.md``):

1. ``GET /api/suggestion`` gives ``{"trial_index": i, "action": {name: value}, "values":
   [...], "ask_preference": true|false, ...}``; 409 means the study is complete: stop;
2. set the device to ``values`` (in the order of ``GET /api/status``'s ``parameters``, in
   their units) and let the participant try it;
3. ask the participant for a label (a category name or its number, 0 the worst) and, when
   ``ask_preference`` is true, whether this action is better or worse than the previous one;
4. ``POST /api/trials`` with ``Content-Type: application/json`` and the body
   ``{"trial_index": i, "label": ..., "preference": "better"|"worse"|null}``. A 200 means
   it is in the study file. With no reply (a timeout, the server restarting) or a 503 (the
   study cannot be written), post the same body again: it is never recorded twice (the reply
   says ``"created": false`` when it already was). A 409 says why it was not recorded
   (another answer is recorded for ``i``, or ``i`` is not the pending trial): ask for the
   suggestion again;
5. repeat.

Run it against a served study, with a simulated participant or answering at the prompt::

    roial serve study.db &
    python examples/device_loop.py --simulate          # answers by itself, to the end
    python examples/device_loop.py --max-trials 3      # you type the participant's answers
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from roial_torch.studies.client import ServerUnreachableError, StudyClient, StudyConflictError, StudyServerError

#: Tries of one answer when the server does not reply or cannot write (a second apart).
ANSWER_TRIES = 10


class SimulatedParticipant:
    """A participant who likes actions near 60 % of every parameter's range: the utility
    ``exp(-mean((u - 0.6)^2) / 0.05)`` of the action ``u`` scaled to the unit cube, in (0, 1],
    cut into as many equal bins as there are categories."""

    def __init__(self, parameters: list[dict], categories: list[dict]) -> None:
        self.parameters, self.num_categories = parameters, len(categories)
        self.previous: float | None = None

    def utility(self, values: list[float]) -> float:
        unit = [(v - p["lower"]) / (p["upper"] - p["lower"]) for v, p in zip(values, self.parameters)]
        return math.exp(-sum((u - 0.6) ** 2 for u in unit) / len(unit) / 0.05)

    def answer(self, values: list[float], ask_preference: bool) -> tuple[int, str | None]:
        u = self.utility(values)
        label = min(self.num_categories - 1, int(u * self.num_categories))
        preference = None
        if ask_preference and self.previous is not None and u != self.previous:
            preference = "better" if u > self.previous else "worse"
        self.previous = u
        return label, preference


def ask_operator(categories: list[dict], ask_preference: bool) -> tuple[int | str | None, str | None]:
    """The participant's answers, typed by the operator (a category name or number; blank skips)."""
    names = ", ".join(f"{c['label']} = {c['name']}" for c in categories)
    label = input(f"  label ({names}; blank: skip): ").strip() or None
    preference = None
    if ask_preference:
        preference = {"b": "better", "w": "worse"}.get(input("  better or worse than the previous [b/w/blank]: ")
                                                       .strip().lower()[:1])
    return label, preference


def apply_to_device(action: dict[str, float]) -> None:
    """Where the device would be set; here the action is printed."""
    print("  device set to " + ", ".join(f"{name} = {value:g}" for name, value in action.items()))


def post_answer(client: StudyClient, trial_index: int, label, preference) -> dict:
    """Post one answer until it is recorded (bounded: :data:`ANSWER_TRIES` tries)."""
    for attempt in range(1, ANSWER_TRIES + 1):
        try:
            return client.answer(trial_index, label, preference)
        except ServerUnreachableError as err:
            problem = err.message
        except StudyServerError as err:
            if err.status != 503:
                raise
            problem = err.message
        print(f"  not recorded yet ({problem}); trying again ({attempt}/{ANSWER_TRIES})", file=sys.stderr)
        time.sleep(1.0)
    raise SystemExit(f"the answer to trial {trial_index} could not be recorded; post it again later")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Drive a served ROIAL study as a device would.")
    p.add_argument("--url", default="http://127.0.0.1:8765", help="what roial serve printed (default: %(default)s)")
    p.add_argument("--token", help="the server's token, if it has one")
    p.add_argument("--simulate", action="store_true", help="answer with a simulated participant")
    p.add_argument("--max-trials", type=int, default=1000, help="stop after this many trials (default: %(default)s)")
    args = p.parse_args(argv)
    client = StudyClient(args.url, token=args.token)
    status = client.status()
    print(f"Study {status['name']!r}: {status['num_trials']} of {status['total_trials']} trials recorded")
    participant = SimulatedParticipant(status["parameters"], status["categories"]) if args.simulate else None
    for _ in range(args.max_trials):
        try:
            trial = client.suggestion()
        except StudyConflictError as done:
            print(f"Stopped: {done.message}")
            return 0
        print(f"Trial {trial['trial_index'] + 1} of {trial['total_trials']} ({trial['phase']})")
        apply_to_device(trial["action"])
        if participant is not None:
            label, preference = participant.answer(trial["values"], trial["ask_preference"])
        else:
            label, preference = ask_operator(status["categories"], trial["ask_preference"])
        try:
            reply = post_answer(client, trial["trial_index"], label, preference)
        except StudyConflictError as conflict:  # answered elsewhere (the live page): take the next
            print(f"  not recorded: {conflict.message}")
            continue
        t = reply["trial"]
        print(f"  recorded: label {t['label_name'] or 'declined'}, preference {t['preference'] or 'none'}")
    print(f"Stopped after {args.max_trials} trials (--max-trials)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

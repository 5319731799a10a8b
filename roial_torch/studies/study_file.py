r"""The TOML study file: :func:`load_study_file`, :func:`parse_study_toml`, :data:`EXAMPLE_STUDY_TOML`.

A study file describes everything fixed before the first participant arrives: the action
space, the answer categories read to the participant, the model hyperparameters and the
schedule. Unknown keys are errors (a misspelt key must never be silently ignored), and every
error is a :class:`~roial_torch.studies.StudyConfigError` naming the file, the key and the
problem.

The format is that of :data:`EXAMPLE_STUDY_TOML` (the paper's exoskeleton study; every key
shown, defaults noted). The defaults are those of the
:data:`~roial_torch.presets.PAPER_EXOSKELETON` preset. A ``finite`` space is given as
``names = [...]``, ``units = [...]`` and ``points = [[...], ...]`` in the ``[space]`` table.
The file's tables are the layout of :meth:`StudyConfig.from_dict
<roial_torch.studies.StudyConfig.from_dict>`, which checks them.
"""

from __future__ import annotations

import os
import sys

from roial_torch.studies.config import StudyConfig
from roial_torch.studies.outline import StudyConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["EXAMPLE_STUDY_TOML", "load_study_file", "parse_study_toml"]


def parse_study_toml(text: str, *, path: str | os.PathLike | None = None) -> StudyConfig:
    """Parse a study file's text (see the module docstring for the format)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise StudyConfigError(f"not valid TOML: {e}", path=path) from None
    return StudyConfig.from_dict(data, path=path if path is not None else "<study file>")


def load_study_file(path: str | os.PathLike) -> StudyConfig:
    """Read and validate a TOML study file.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        StudyConfigError: naming the file, the key and the problem.
    """
    with open(path, "rb") as fh:
        raw = fh.read()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise StudyConfigError(f"not UTF-8 text ({e})", path=path) from None
    return parse_study_toml(text, path=path)

#: A complete study file: the paper's exoskeleton study, every key shown with its default.
EXAMPLE_STUDY_TOML = """\
[study]
name = "exoskeleton gait preferences"   # required
seed = 0                                 # default 0
training_trials = 30                     # default 30
validation_trials = 10                   # default 10

[space]
type = "grid"                            # "grid", "box" or "finite"

[[space.parameters]]
name = "step length"
lower = 0.09
upper = 0.18
num_values = 10                          # or: step = 0.01 (grid); neither: continuous (box)
units = "m"

[[space.parameters]]
name = "step duration"
lower = 0.85
upper = 1.15
num_values = 7
units = "s"

[[space.parameters]]
name = "pelvis roll"
lower = 5.5
upper = 9.5
num_values = 5
units = "deg"

[[space.parameters]]
name = "pelvis pitch"
lower = 10.5
upper = 14.5
num_values = 5
units = "deg"

# Ordered from worst (label 0, the region of avoidance) to best; at least 2.
[[categories]]
name = "very bad"
description = "You feel unsafe or uncomfortable, to the point that you never want to repeat this gait."

[[categories]]
name = "bad"
description = "You dislike the gait but do not feel unsafe or uncomfortable."

[[categories]]
name = "neutral"
description = "You neither dislike nor like the gait and would be willing to try it again."

[[categories]]
name = "good"
description = "You like the gait and would be willing to walk with it for a long time."

[model]
lengthscales = [0.02, 0.08, 1.0, 1.2]   # required, one per parameter, in its units
outputscale = 1.0                        # default 1.0
utility_noise = 1e-5                     # default 1e-5 (white variance on the latent utility)
thresholds = [-0.5, 0.0, 0.5]            # r - 1 increasing; default -0.5, 0.0, 0.5, ... (step 0.5)
ordinal_noise = 0.1                      # c_o, default 0.1
preference_noise = 0.015                 # c_p, default 0.015
link = "logit"                           # "logit" (default) or "probit"
refit_every = 5                          # refit hyperparameters every k trials; omit for never
# or the whole refit policy as a table (instead of refit_every):
# [model.refit]
# every = 5
# start_after = 10                       # no refit before 10 training trials
# learn = ["ordinal_noise", "threshold_gaps"]

[acquisition]
name = "roial"                           # a built-in name or "package.module:attr"; default "roial"
roi_lambda = 0.45                        # ROI: mu + lambda sigma > b_1; default 0.45
subset_size = 500                        # M random unsampled candidates, or "all"; default 500
# [acquisition.options]                  # keyword arguments of an acquisition class, e.g.
# beta = 4.0                             # for botorch.acquisition:UpperConfidenceBound
"""

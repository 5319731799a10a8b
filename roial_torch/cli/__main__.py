"""``python -m roial_torch.cli``: the ``roial`` command."""

import sys

from roial_torch.cli import main

sys.exit(main())

"""``python -m roial_torch.cli``: the ``roial`` command."""

import sys

from roial_torch.cli import main

if __name__ == "__main__":  # not when a spawned worker process (roial sweep --workers N) imports it
    sys.exit(main())

"""``python -m twabr_drake.cli``: the ``twabr`` command."""

import sys

from twabr_drake.cli import main

sys.exit(main())

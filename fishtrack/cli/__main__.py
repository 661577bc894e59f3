"""``python -m fishtrack.cli``: the same as the ``fishtrack`` console script."""

import sys

from fishtrack.cli import main

sys.exit(main())

"""``python -m fishtrack`` runs the command line, like the ``fishtrack`` script."""

import sys

from fishtrack.cli import main

sys.exit(main())

"""``python -m hullsplat``: the command line, as the ``hullsplat`` script."""

import sys

from hullsplat.tools.cli import main

sys.exit(main())

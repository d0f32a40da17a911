"""``python -m gpc`` is the ``gpc`` command."""

import sys

from gpc.cli import main

sys.exit(main())

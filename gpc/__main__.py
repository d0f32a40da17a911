"""``python -m gpc``: the ``gpc`` command."""

import sys

from gpc.app.cli import main

sys.exit(main())

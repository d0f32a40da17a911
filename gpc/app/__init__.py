"""The composition root: the ``gpc`` command and everything that wires learners, teachers and observers.

This is the one place under ``gpc/`` that imports ``teachers``, ``viz``, ``rerun`` or ``pynput``. Importing it
sets BLAS to one thread before numpy loads (``gpc/__init__`` imports nothing heavy, so this runs first), and
keeps Rerun's own log lines off stderr: a fault in its file sink (a full disk) would otherwise print coloured
ERROR lines on top of the one line gpc says about the same fault (``RUST_LOG``, when set, still decides).
"""

import os

from gpc._threads import one_blas_thread

one_blas_thread()
os.environ.setdefault("RUST_LOG", "off")

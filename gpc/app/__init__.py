"""The composition root: the ``gpc`` command and everything that wires learners, teachers and observers.

This is the one place under ``gpc/`` that imports ``teachers``, ``viz``, ``rerun`` or ``pynput``. Importing it
sets BLAS to one thread before numpy loads (``gpc/__init__`` imports nothing heavy, so this runs first).
"""

from gpc._threads import one_blas_thread

one_blas_thread()

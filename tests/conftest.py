"""How the suite spreads over processes (``make test`` runs ``pytest -n auto --dist loadgroup``, pytest-xdist).

Each test file runs whole on one worker, so that its module-scoped fixtures (the recorded sessions that many of
its tests read) are made once. Two kinds of test share a worker across files: those that start Ray, and those
that check no shared-memory segment is left in /dev/shm, which Ray's object store would make at the same time.
Without pytest-xdist the marks are ignored and everything runs in one process, as before.
"""

import re

import pytest

SHARED_MEMORY_GROUP = "ray-and-shared-memory"
"""Ray sessions and /dev/shm checks, never at the same time as each other."""

_RAY_FILES = {"test_backends.py", "test_tune.py", "test_shared_memory.py"}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        name = item.path.name
        uses_ray = name in _RAY_FILES or re.search(r"(^|_)ray(_|$|\[)", item.name) is not None
        item.add_marker(pytest.mark.xdist_group(SHARED_MEMORY_GROUP if uses_ray else name))

"""The core never imports the app's packages: checked statically and in a fresh interpreter."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = ("teachers", "viz", "rerun", "pynput", "gpc.app")
CORE = sorted(p for p in (ROOT / "gpc").rglob("*.py") if "app" not in p.relative_to(ROOT / "gpc").parts)


def imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def forbidden(name: str) -> bool:
    return any(name == f or name.startswith(f + ".") for f in FORBIDDEN)


def module_name(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts)


def test_the_core_is_what_the_test_thinks():
    names = {module_name(p) for p in CORE}
    assert {"gpc.agent", "gpc.loop", "gpc.registry", "gpc.protocols"} <= names
    assert not any(n.startswith("gpc.app") for n in names)


@pytest.mark.parametrize("path", [p for p in CORE if p.name != "__main__.py"], ids=module_name)
def test_no_core_module_imports_the_app_packages(path):
    bad = sorted(n for n in imported_modules(path) if forbidden(n))
    assert not bad, f"{module_name(path)} imports {bad}; only gpc.app may"


def test_importing_every_core_module_loads_none_of_them():
    modules = [module_name(p) for p in CORE if p.name not in ("__main__.py",) and p.stem != "__init__"]
    probe = (
        "import importlib, sys\n"
        f"for name in {modules!r}: importlib.import_module(name)\n"
        f"bad = sorted(m for m in sys.modules if any(m == f or m.startswith(f + '.') for f in {FORBIDDEN!r}))\n"
        "print(','.join(bad))\n"
    )
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "", f"importing the core loaded {run.stdout.strip()}"


def test_the_app_is_where_they_are_wired():
    app = [p for p in (ROOT / "gpc" / "app").rglob("*.py")]
    wired = set().union(*(imported_modules(p) for p in app))
    assert any(n.startswith("teachers") for n in wired) and any(n.startswith("viz") for n in wired)

"""Every module imports under ``python -OO`` (no docstring is used as data)."""

from __future__ import annotations

import pkgutil
import subprocess
import sys

import roial_torch


def test_every_module_imports_without_docstrings():
    modules = pkgutil.walk_packages(roial_torch.__path__, "roial_torch.")
    names = sorted(m.name for m in modules if not m.name.endswith(".__main__"))  # __main__ runs the CLI
    assert "roial_torch.cli.study" in names and "roial_torch.loop.strategy" in names
    code = "import importlib\nfor n in %r:\n    importlib.import_module(n)\n" % (names,)
    proc = subprocess.run([sys.executable, "-OO", "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]

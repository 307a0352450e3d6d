"""Noise filtered precisely: rtamt's import-time DeprecationWarnings are hidden in pytest by
message and module (pyproject.toml), while a DeprecationWarning of our own still shows."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_rtamt_import_warnings_are_filtered_and_ours_still_show(tmp_path):
    probe = tmp_path / "test_probe.py"
    probe.write_text("import warnings\n\nimport rtamt  # noqa: F401\n\n\n"
                     "def test_ours():\n"
                     "    warnings.warn('our old API is deprecated', DeprecationWarning)\n")
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
         "-c", str(ROOT / "pyproject.toml"), "--rootdir", str(tmp_path), str(probe)],
        capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "our old API is deprecated" in result.stdout  # ours: in the warnings summary
    assert "typing.io" not in result.stdout  # rtamt's and antlr4's: filtered

"""Where the running code comes from: package version, source revision, packaged data."""

from __future__ import annotations

import functools
import platform
import subprocess
from pathlib import Path

from clutch_ros import __version__

__all__ = ["DATA_DIR", "SOURCE_ROOT", "git_revision", "provenance"]

DATA_DIR = Path(__file__).resolve().parents[1] / "data"
"""The data files shipped inside the package (gains, explicit-MPC partitions)."""

SOURCE_ROOT = Path(__file__).resolve().parents[2]
"""The checkout the package runs from, when it runs from one (holds ``.git``)."""


@functools.lru_cache(maxsize=1)
def git_revision() -> str:
    """``<sha>`` (``-dirty`` when tracked files under the package changed) of the source checkout, or ``""``."""
    if not (SOURCE_ROOT / ".git").exists():
        return ""
    try:
        sha = subprocess.run(["git", "-C", str(SOURCE_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(SOURCE_ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""
    return f"{sha}-dirty" if dirty else sha


def provenance() -> dict[str, str]:
    """Package version, git revision and Python version of the running code."""
    return {"package_version": __version__, "git_revision": git_revision(), "python": platform.python_version()}

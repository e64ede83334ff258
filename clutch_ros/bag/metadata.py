"""What a bag records about its run: configuration, parameters, strategy changes, provenance.

Two MCAP metadata records are written by the recorder:

``clutch_ros.config`` (at start, so a killed recorder keeps it)
    ``run_config`` (the launcher's JSON), ``package_version``, ``git_revision``,
    ``recorder`` (the recorder's own parameters), ``topics``.
``clutch_ros.run`` (at close)
    ``parameters`` (every node's parameters, read through its parameter
    services, as YAML), ``parameter_changes`` and ``strategy_changes`` (from
    ``/parameter_events``), ``controller`` (the strategy at the end) and the
    message counts.

Values are strings; structured ones are YAML (JSON is valid YAML).
"""

from __future__ import annotations

import functools
import platform
import subprocess
from pathlib import Path
from typing import Any

import yaml

from .. import __version__

__all__ = ["CONFIG_RECORD", "RUN_RECORD", "provenance", "git_revision", "parse_record"]

CONFIG_RECORD = "clutch_ros.config"
RUN_RECORD = "clutch_ros.run"


@functools.lru_cache(maxsize=1)
def git_revision() -> str:
    """``<sha>`` (``-dirty`` when the tree has changes) of the source checkout, or ``""``."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return ""
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""
    return f"{sha}-dirty" if dirty else sha


def provenance() -> dict[str, str]:
    """Package version, git revision and Python version of the running code."""
    return {"package_version": __version__, "git_revision": git_revision(), "python": platform.python_version()}


def parse_record(record: dict[str, str]) -> dict[str, Any]:
    """A metadata record with its YAML values parsed (strings that are not YAML stay as they are)."""
    parsed: dict[str, Any] = {}
    for key, text in record.items():
        try:
            parsed[key] = yaml.safe_load(text) if text else text
        except yaml.YAMLError:
            parsed[key] = text
    return parsed

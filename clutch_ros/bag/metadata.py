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

from typing import Any

import yaml

from clutch_ros.core.provenance import provenance

__all__ = ["CONFIG_RECORD", "RUN_RECORD", "provenance", "parse_record"]

CONFIG_RECORD = "clutch_ros.config"
RUN_RECORD = "clutch_ros.run"


def parse_record(record: dict[str, str]) -> dict[str, Any]:
    """A metadata record with its YAML values parsed (strings that are not YAML stay as they are)."""
    parsed: dict[str, Any] = {}
    for key, text in record.items():
        try:
            parsed[key] = yaml.safe_load(text) if text else text
        except yaml.YAMLError:
            parsed[key] = text
    return parsed

"""Print the README's parameter tables from the parameter dataclasses (the single source)."""

from __future__ import annotations

import dataclasses
import importlib
import sys
from pathlib import Path

TABLES = [
    ("plant: physics (also read by reference and controller as the nominal model)", "clutch_ros.core.params", "DrivelineParams"),
    ("plant: node", "clutch_ros.core.params", "PlantNodeParams"),
    ("controller", "clutch_ros.control.supervisor", "ControllerParams"),
    ("controller: PI tuning (strategy pi)", "clutch_ros.control.pi", "PiParams"),
    ("reference", "clutch_ros.control.reference", "ReferenceParams"),
    ("recorder", "clutch_ros.ros.recorder", "RecorderParams"),
]


def _default(field: dataclasses.Field) -> str:  # type: ignore[type-arg]
    value = field.default if field.default is not dataclasses.MISSING else field.default_factory()  # type: ignore[misc]
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, tuple):
        return "[" + ", ".join(f"{v:.4g}" for v in value) + "]"
    if isinstance(value, str):
        return f"`{value}`" if value else '""'
    return str(value).lower() if isinstance(value, bool) else str(value)


def table(cls: type) -> str:
    rows = ["| parameter | default | unit | range | description |", "|---|---|---|---|---|"]
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if meta.get("choices"):
            allowed = " / ".join(meta["choices"])
        elif meta.get("lo") is not None or meta.get("hi") is not None:
            allowed = f"{meta.get('lo'):g} .. {meta.get('hi'):g}"
        else:
            allowed = ""
        note = " (read-only)" if meta.get("read_only") else ""
        rows.append(f"| `{f.name}` | {_default(f)} | {meta.get('unit', '')} | {allowed} | {meta.get('description', '')}{note} |")
    return "\n".join(rows)


BEGIN, END = "<!-- parameter tables: begin -->", "<!-- parameter tables: end -->"


def tables() -> str:
    parts = []
    for title, module, name in TABLES:
        cls = getattr(importlib.import_module(module), name)
        parts.append(f"#### {title}\n\n{table(cls)}\n")
    return "\n".join(parts)


def main(argv: list[str]) -> int:
    """Print the tables, or with ``--write README.md`` replace the marked block in that file."""
    if len(argv) == 2 and argv[0] == "--write":
        path = Path(argv[1])
        text = path.read_text()
        head, rest = text.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        path.write_text(f"{head}{BEGIN}\n{tables()}{END}{tail}")
        return 0
    print(tables())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

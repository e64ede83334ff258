"""Write docs/parameters.md, every node's parameter tables, from the parameter dataclasses (the single source).

``python scripts/param_tables.py`` prints the document; ``--write docs/parameters.md`` writes it.
Only ROS-free modules are imported (the node registry of :mod:`clutch_ros.analysis.configuration`),
so the tables are generated without rclpy.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

from clutch_ros.analysis.configuration import NODE_PARAMETERS, ParameterGroup
from clutch_ros.bag.recording import LIST_PARAMETERS

HEADER = """# Node parameters

Generated from the parameter dataclasses by `python scripts/param_tables.py --write docs/parameters.md`
(`test/test_readme.py` checks that it is up to date); edit the dataclasses, not this file.

Each node declares only the parameters it reads. A parameter file (`--params-file`) needs only the values
that differ from these defaults; a key that no node declares is warned of at start-up, naming the nearest
known name (`--strict` on `clutch_ros sim` and `clutch_ros launch` makes it an error). The last column says
whether `ros2 param set` may change a parameter on the running node: *live* changes are validated and
applied, *read-only* ones are refused with a reason (the node reads them once, at start).
"""


def _default(field: dataclasses.Field[Any]) -> str:
    value = field.default if field.default is not dataclasses.MISSING else field.default_factory()  # type: ignore[misc]
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, tuple):
        return "[" + ", ".join(f"{v:.4g}" for v in value) + "]"
    if isinstance(value, str):
        return f"`{value}`" if value else '""'
    return str(value).lower() if isinstance(value, bool) else str(value)


def _range(meta: Any) -> str:
    if meta.get("choices"):
        return " / ".join(meta["choices"])
    if meta.get("lo") is not None or meta.get("hi") is not None:
        return f"{meta.get('lo'):g} .. {meta.get('hi'):g}"
    return ""


def table(group: ParameterGroup) -> str:
    """The Markdown table of one parameter group."""
    rows = ["| parameter | default | unit | range | description | at run time |", "|---|---|---|---|---|---|"]
    for f in group.declared():
        meta = f.metadata
        when = "read-only" if group.is_read_only(f) else "live"
        rows.append(f"| `{f.name}` | {_default(f)} | {meta.get('unit', '')} | {_range(meta)} | "
                    f"{meta.get('description', '')} | {when} |")
    return "\n".join(rows)


def document() -> str:
    """The whole of docs/parameters.md."""
    parts = [HEADER]
    for node, groups in NODE_PARAMETERS.items():
        parts.append(f"## {node}\n")
        for group in groups:
            note = f" {group.note[0].upper()}{group.note[1:]}." if group.note else ""
            which = "" if not group.fields else f" ({len(group.fields)} of its fields)"
            parts.append(f"### {node}: {group.title}\n\n`{group.cls.__name__}`{which}.{note}\n\n{table(group)}\n")
        if node == "recorder":
            rows = ["| parameter | default | unit | range | description | at run time |",
                    "|---|---|---|---|---|---|"]
            rows += [f"| `{name}` | unset | | | list of strings: {text} | read-only |"
                     for name, text in LIST_PARAMETERS.items()]
            parts.append("### recorder: topics\n\nString arrays, declared without a default.\n\n"
                         + "\n".join(rows) + "\n")
    return "\n".join(parts)


def main(argv: list[str]) -> int:
    """Print the document, or with ``--write PATH`` write it there."""
    if len(argv) == 2 and argv[0] == "--write":
        Path(argv[1]).write_text(document())
        return 0
    if argv:
        print("usage: param_tables.py [--write docs/parameters.md]", file=sys.stderr)
        return 2
    sys.stdout.write(document())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""The README and docs/parameters.md stay true: every topic and parameter is documented as the code declares it."""

import subprocess
import sys
from pathlib import Path

from clutch_ros.core.topics import TOPICS

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_every_topic_is_in_the_interface_table_with_its_type():
    for topic in TOPICS:
        row = next((line for line in README.splitlines() if line.startswith(f"| `{topic.name}` |")), None)
        assert row is not None, topic.name
        assert topic.type in row, topic.name


def test_parameter_tables_in_docs_match_the_dataclasses_and_are_generated_without_rclpy():
    """docs/parameters.md is what scripts/param_tables.py writes from the dataclasses, in a process without rclpy."""
    code = ("import runpy, sys; ns = runpy.run_path('scripts/param_tables.py'); sys.stdout.write(ns['document']()); "
            "sys.exit(3 if any(m == 'rclpy' or m.startswith('rclpy.') for m in sys.modules) else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env={"PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr or "rclpy was imported"
    assert (ROOT / "docs" / "parameters.md").read_text() == out.stdout, \
        "run: python scripts/param_tables.py --write docs/parameters.md"
    assert "(docs/parameters.md)" in README
    assert "<!-- parameter tables: begin -->" not in README


def test_parameter_tables_name_every_parameter_each_node_declares():
    from clutch_ros.analysis.configuration import NODE_PARAMETERS, node_parameter_names

    text = (ROOT / "docs" / "parameters.md").read_text()
    for node in NODE_PARAMETERS:
        section = text.split(f"\n## {node}\n", 1)[1].split("\n## ", 1)[0]
        rows = [line.split("|")[1].strip().strip("`") for line in section.splitlines() if line.startswith("| `")]
        assert rows == list(node_parameter_names(node)), node
        assert all(line.rstrip().endswith(("| live |", "| read-only |")) for line in section.splitlines()
                   if line.startswith("| `")), node


def test_readme_gives_the_two_commands_and_ci_runs_the_test_command():
    assert "make launch" in README and "make test" in README
    assert "make test" in (ROOT / ".ci" / "run").read_text()

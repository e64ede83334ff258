"""The README stays true: every topic and every parameter is documented as the code declares it."""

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


def test_parameter_tables_match_the_dataclasses():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "param_tables.py")], capture_output=True,
                         text=True, check=True, cwd=ROOT, env={"PYTHONPATH": str(ROOT)})
    begin, end = "<!-- parameter tables: begin -->", "<!-- parameter tables: end -->"
    block = README.split(begin, 1)[1].split(end, 1)[0]
    assert block.strip() == out.stdout.strip(), "run: python scripts/param_tables.py --write README.md"


def test_readme_gives_the_two_commands_and_ci_runs_the_test_command():
    assert "make launch" in README and "make test" in README
    assert "make test" in (ROOT / ".ci" / "run").read_text()

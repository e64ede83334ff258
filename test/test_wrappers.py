"""The ``ros2 run`` executables in lib/clutch_ros: each runs the install's own ``clutch_ros`` console script."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NODES = ("plant", "controller", "reference", "recorder", "estimator")

# Stands in for the console script: writes its process id and arguments, one a line.
FAKE_CLI = """#!/bin/sh
{{ echo "$$"; for arg in "$@"; do echo "$arg"; done; }} > "{out}"
exit 7
"""


def install(prefix: Path, node: str) -> Path:
    """Put ``scripts/<node>`` into ``prefix/lib/clutch_ros`` the way setup.py's data_files does (a copy)."""
    target = prefix / "lib" / "clutch_ros" / node
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOT / "scripts" / node, target)  # follows the link, keeps the mode
    return target


def fake_cli(path: Path, out: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(FAKE_CLI.format(out=out))
    path.chmod(0o755)


def poisoned_path(tmp_path: Path) -> tuple[dict[str, str], Path]:
    """An environment whose PATH starts with a ``python3`` and ``python`` that only leave a trace."""
    bin_dir, trace = tmp_path / "poison", tmp_path / "python_was_run"
    bin_dir.mkdir()
    for name in ("python3", "python"):
        (bin_dir / name).write_text(f'#!/bin/sh\ntouch "{trace}"\nexit 99\n')
        (bin_dir / name).chmod(0o755)
    env = os.environ.copy()
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    return env, trace


def test_one_wrapper_source_serves_all_four_nodes_and_setup_installs_them() -> None:
    sources = {(ROOT / "scripts" / node).resolve() for node in NODES}
    assert len(sources) == 1, sources
    assert os.access(sources.pop(), os.X_OK)
    setup = (ROOT / "setup.py").read_text()
    assert 'node_executables = ["plant", "controller", "reference", "recorder", "estimator"]' in setup
    assert '("lib/" + package_name, ["scripts/" + name for name in node_executables])' in setup


@pytest.mark.parametrize("node", NODES)
def test_the_wrapper_execs_the_console_script_in_the_prefix_bin(tmp_path: Path, node: str) -> None:
    prefix, out = tmp_path / "prefix", tmp_path / "argv"
    wrapper = install(prefix, node)
    fake_cli(prefix / "bin" / "clutch_ros", out)
    env, python_trace = poisoned_path(tmp_path)
    args = ["--ros-args", "-p", "bag:=with space", "-p", "x:='*'"]
    proc = subprocess.Popen([str(wrapper), *args], env=env, cwd=tmp_path)
    assert proc.wait(timeout=10) == 7
    lines = out.read_text().splitlines()
    assert lines[0] == str(proc.pid), "the console script ran in a child, not in place of the wrapper (exec)"
    assert lines[1:] == [node, *args]
    assert not python_trace.exists()


def test_a_console_script_next_to_the_wrapper_comes_first(tmp_path: Path) -> None:
    prefix, out, other = tmp_path / "prefix", tmp_path / "argv", tmp_path / "other"
    wrapper = install(prefix, "plant")
    fake_cli(wrapper.parent / "clutch_ros", out)
    fake_cli(prefix / "bin" / "clutch_ros", other)
    run = subprocess.run([str(wrapper), "--ros-args"], timeout=10)
    assert run.returncode == 7
    assert out.read_text().splitlines()[1:] == ["plant", "--ros-args"]
    assert not other.exists()


def test_without_a_console_script_it_names_where_it_looked_and_exits_127(tmp_path: Path) -> None:
    prefix = tmp_path / "prefix"
    wrapper = install(prefix, "controller")
    (prefix / "bin").mkdir()
    (prefix / "bin" / "clutch_ros").write_text("not executable\n")  # present but not runnable: skipped
    env, python_trace = poisoned_path(tmp_path)
    run = subprocess.run([str(wrapper), "--ros-args"], env=env, capture_output=True, text=True, timeout=10)
    assert run.returncode == 127
    here = str(wrapper.parent)
    assert f"{here}/clutch_ros" in run.stderr and f"{here}/../../bin/clutch_ros" in run.stderr, run.stderr
    assert "controller" in run.stderr
    assert not python_trace.exists()

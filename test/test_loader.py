"""Building a controller away from the control path (control/loader.py): the child process and its reply."""

from __future__ import annotations

import io
import time

import numpy as np
import pytest

from clutch_ros.control import loader
from clutch_ros.control.supervisor import ControllerParams, controller_options
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Measurement, ReferenceSample


def test_a_reply_comes_back_with_its_arrays_writable_and_equal():
    arrays = {"a": np.arange(100_000, dtype=np.float64), "b": np.arange(12, dtype=np.int64).reshape(3, 4)}
    view_base = np.zeros(10)
    stream = io.BytesIO()
    loader._write_reply(stream, ("ok", {"arrays": arrays, "tail": view_base[2:5], "name": "x"}))
    stream.seek(0)
    status, payload = loader._read_reply(io.BufferedReader(stream))  # type: ignore[arg-type]
    assert status == "ok" and payload["name"] == "x"
    for key, value in arrays.items():
        np.testing.assert_array_equal(payload["arrays"][key], value)
        assert payload["arrays"][key].flags.writeable
    payload["arrays"]["a"][0] = 5.0  # the locator writes into its arrays
    assert payload["tail"].shape == (3,)


def test_a_truncated_reply_reads_as_none():
    stream = io.BytesIO()
    loader._write_reply(stream, ("ok", np.arange(1000.0)))
    data = stream.getvalue()
    for cut in (0, 4, 20, len(data) - 1):
        assert loader._read_reply(io.BufferedReader(io.BytesIO(data[:cut]))) is None  # type: ignore[arg-type]


def test_a_child_builds_a_controller_that_steps_as_one_built_here_and_reports_a_failure():
    plant = DrivelineParams()
    options = controller_options("pwlq", ControllerParams())
    y = Measurement(0, 150.0, 0.0, 0.0, 60.0, 0.0, 0.0)
    ref = ReferenceSample(0, 0.0)
    child = loader.build_in_process("pwlq", plant, options)
    here = loader.make_controller("pwlq", plant, options)
    assert child.step(y, ref).command == here.step(y, ref).command
    with pytest.raises(RuntimeError, match="nonsense"):
        loader.build_in_process("nonsense", plant, {})


def test_the_loader_hands_over_a_built_controller_once():
    build = loader.StrategyLoader(process_built=frozenset())
    build.start("pwlq", DrivelineParams(), controller_options("pwlq", ControllerParams()),
                warm_input=(Measurement(0, 150.0, 0.0, 0.0, 60.0, 0.0, 0.0), ReferenceSample(0, 0.0)))
    assert build.pending == "pwlq"
    end = time.monotonic() + 30
    result = None
    while result is None and time.monotonic() < end:
        result = build.poll()
        time.sleep(0.01)
    assert result is not None and result.controller is not None and result.error == ""
    assert build.poll() is None and build.pending == ""

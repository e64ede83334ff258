"""RunTrace: validation that names the field, derived fields, and its tabular round trip."""

from __future__ import annotations

import numpy as np
import pytest

from clutch_ros.core.trace import DEFAULT_LOCK_BAND, INPUT_NAMES, STATE_NAMES, RunTrace, TraceError


def plain(n: int = 5, **extra: object) -> RunTrace:
    t = np.arange(n) * 0.01
    return RunTrace(time=t, engine_speed=100.0 - 10.0 * np.arange(n), clutch_speed=np.full(n, 80.0),
                    wheel_speed=np.ones(n), engine_torque=np.ones(n), clutch_torque=np.ones(n),
                    shaft_torque=np.ones(n), **extra)


def test_optional_fields_default_to_unknown() -> None:
    trace = plain()
    assert np.all(np.isnan(trace.reference)) and np.all(np.isnan(trace.compute_time_us))
    assert np.all(trace.controller_mode == -1) and not trace.infeasible.any()
    assert list(trace.strategy) == [""] * 5
    assert not trace.has("reference") and trace.has("engine_speed")


def test_locked_is_derived_from_the_slip_band_when_not_recorded() -> None:
    trace = plain()  # slip 20, 10, 0, -10, -20 rad/s
    np.testing.assert_array_equal(trace.locked, [False, False, True, False, False])
    assert trace.metadata["locked_source"] == "slip_band"
    wide = RunTrace(**{f: getattr(trace, f) for f in trace.array_fields() if f != "locked"}, lock_band=15.0)
    np.testing.assert_array_equal(wide.locked, [False, True, True, True, False])
    assert DEFAULT_LOCK_BAND == 0.5


@pytest.mark.parametrize(("field", "value", "message"), [
    ("reference", np.ones(4), "trace field 'reference': has 4 samples, time has 5"),
    ("strategy", ["a"] * 6, "trace field 'strategy': has 6 samples"),
    ("locked", np.ones(3, dtype=bool), "trace field 'locked'"),
])
def test_misaligned_arrays_name_the_field(field: str, value: object, message: str) -> None:
    with pytest.raises(TraceError, match=message):
        plain(**{field: value})


def test_time_must_not_go_back() -> None:
    with pytest.raises(TraceError, match="'time'"):
        RunTrace(time=[0.0, 0.02, 0.01], engine_speed=[1, 2, 3], clutch_speed=[1, 2, 3], wheel_speed=[1, 2, 3],
                 engine_torque=[1, 2, 3], clutch_torque=[1, 2, 3], shaft_torque=[1, 2, 3])


def test_unknown_columns_are_refused() -> None:
    trace = plain()
    columns = {f: getattr(trace, f) for f in trace.array_fields()}
    with pytest.raises(TraceError, match="'engine_sped': is not a trace field"):
        RunTrace.from_columns({**columns, "engine_sped": columns["engine_speed"]})


def test_pandas_round_trip_and_views() -> None:
    trace = plain(clutch_demand=np.arange(5.0), engine_request=np.full(5, 7.0), controller_region=[1, 2, 3, 4, 5],
                  strategy=["pi"] * 5, metadata={"bag": "x"})
    back = RunTrace.from_pandas(trace.to_pandas(), metadata=trace.metadata)
    for name in trace.array_fields():
        np.testing.assert_array_equal(getattr(back, name), getattr(trace, name))
    assert trace.states().shape == (5, len(STATE_NAMES)) and trace.inputs().shape == (5, len(INPUT_NAMES))
    np.testing.assert_array_equal(trace.inputs()[:, 0], np.arange(5.0))
    part = trace.slice(1, 3)
    assert len(part) == 2 and part.metadata["bag"] == "x"
    np.testing.assert_array_equal(part.controller_region, [2, 3])
    assert trace.dt == pytest.approx(0.01)

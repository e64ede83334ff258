"""Between bags and :class:`~clutch_ros.core.trace.RunTrace`: the topics of docs/interface.md as aligned arrays.

:func:`load_trace` reads a recorded launch. Samples are the stamps of
``/driveline/joint_states``; every other topic is matched to them by header
stamp: the command, the controller status, the plant status and the vehicle
topics by equal stamp, the reference by the latest stamp at or before the
sample (it may come at its own rate). Joints, reference fields and status keys
are looked up by name. Where several writers published a command or a
reference for one stamp, the one kept is the writer's the plant (commands) or
the controller (references) named in its status as the one it obeyed
(``command_writer``, ``reference_writer``; docs/interface.md).

:func:`write_trace` is the inverse: it serializes a trace into the same
topics, so the analysis can be tested on runs with known answers and the
headless simulator can store its runs as bags. Serialization uses the
installed ``.msg`` definitions (rosbags' CDR serializer); nothing here imports
rclpy.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from rosbags.interfaces import Nodetype

from clutch_ros.bag import cdr
from clutch_ros.bag.metadata import RUN_RECORD, parse_record
from clutch_ros.bag.reader import BagError, BagReader, CorruptBagError
from clutch_ros.bag.schema import full_type_name, type_store
from clutch_ros.bag.writer import BagWriter
from clutch_ros.core.topics import JOINTS, REFERENCE_FIELDS, TOPICS, topic
from clutch_ros.core.trace import DEFAULT_LOCK_BAND, RunTrace

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = [
    "STATE_TOPIC", "COMMAND_TOPIC", "REFERENCE_TOPIC", "ESTIMATE_TOPIC", "ESTIMATOR_STATUS_TOPIC", "ANALYSIS_TOPICS",
    "MissingTopicError", "encoder", "load_trace", "write_trace", "trace_messages", "status_values",
    "stamp_of", "recover_bag", "stamped_types", "cdr_stamp_ns",
]

STATE_TOPIC = "/driveline/joint_states"
COMMAND_TOPIC = "/clutch/command"
REFERENCE_TOPIC = "/driveline/reference"
ESTIMATE_TOPIC = "/driveline/estimate"
ESTIMATOR_STATUS_TOPIC = "/estimator/status"
ANALYSIS_TOPICS = (STATE_TOPIC, COMMAND_TOPIC, REFERENCE_TOPIC)
"""Topics without which a launch cannot be evaluated."""

class MissingTopicError(BagError):
    """A topic the analysis needs is absent from the bag, or holds no messages."""

    def __init__(self, path: Path, missing: Sequence[str], present: Iterable[str]) -> None:
        have = ", ".join(sorted(present)) or "none"
        super().__init__(f"{str(path)!r} lacks {', '.join(missing)} (topics in the bag: {have})")
        self.missing = tuple(missing)


# ----------------------------------------------------------------------------- encoding
@functools.cache
def encoder(type_name: str) -> Callable[[Mapping[str, Any]], bytes]:
    """CDR encoder for ``type_name`` taking a nested mapping of field values.

    A field left out takes its zero value (0, ``False``, ``""``, an empty sequence,
    a message of zero values); a fixed-size array is padded with them.
    """
    store, name = type_store(type_name), full_type_name(type_name)
    return lambda fields: bytes(store.serialize_cdr(_message(store, name, fields), name))


def _message(store: Typestore, name: str, fields: Mapping[str, Any] | None) -> Any:
    """The rosbags message object of type ``name`` with the values in ``fields``."""
    fields = fields or {}
    _, entries = store.fielddefs[name]
    return store.types[name](*(_field(store, desc, fields.get(field)) for field, desc in entries))


def _field(store: Typestore, desc: Any, value: Any) -> Any:
    kind, detail = desc
    if kind == Nodetype.NAME:
        return _message(store, detail, value)
    if kind == Nodetype.BASE:
        base = detail[0]
        if base == "string":
            return "" if value is None else str(value)
        if base == "bool":
            return bool(value)
        return (float if base.startswith("float") else int)(value or 0)
    (item_kind, item), length = detail
    values = list(value) if value is not None else []
    if kind == Nodetype.ARRAY:
        values = values[:length] + [None] * (length - len(values))
    if item_kind == Nodetype.NAME:
        return [_message(store, item, v) for v in values]
    if item[0] == "string":
        return ["" if v is None else str(v) for v in values]
    dtype = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8}.get(item[0], item[0])
    return np.array([0 if v is None else v for v in values], dtype=dtype)


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def _header(ns: int, frame: str = "") -> dict[str, Any]:
    return {"stamp": _stamp(ns), "frame_id": frame}


def _text(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


def _status(ns: int, name: str, values: Mapping[str, Any]) -> dict[str, Any]:
    return {"header": _header(ns), "status": [{
        "level": 0, "name": name, "message": "", "hardware_id": "clutch_ros",
        "values": [{"key": k, "value": _text(v)} for k, v in values.items()]}]}


def _angles(time: np.ndarray, speed: np.ndarray) -> np.ndarray:
    if time.size < 2:
        return np.zeros_like(speed)
    increments = 0.5 * (speed[1:] + speed[:-1]) * np.diff(time)
    return np.concatenate([[0.0], np.cumsum(increments)])


def trace_messages(trace: RunTrace) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """``(topic, stamp_ns, fields)`` for every sample of ``trace``, in time order.

    Commands, references, vehicle and status topics are emitted only for the
    samples where the trace holds a value for them.
    """
    stamps = np.round(trace.time * 1e9).astype(np.int64)
    angles = [_angles(trace.time, s) for s in (trace.engine_speed, trace.clutch_speed, trace.wheel_speed)]
    has_command = np.isfinite(trace.clutch_demand) & np.isfinite(trace.engine_request)
    reference = np.column_stack([trace.reference, trace.reference_d1, trace.reference_d2, trace.reference_d3,
                                 trace.engine_launch_speed, trace.pedal])
    has_reference = np.isfinite(trace.reference)
    has_controller = trace.has("strategy") or trace.has("controller_mode") or trace.has("compute_time_us")
    for k, ns in enumerate(stamps):
        ns = int(ns)
        if k == 0:
            yield "/driveline/launch", ns, _status(ns, "plant", {"launch": 0})
        yield "/clock", ns, {"clock": _stamp(ns)}
        yield STATE_TOPIC, ns, {
            "header": _header(ns), "name": list(JOINTS),
            "position": [float(a[k]) for a in angles],
            "velocity": [float(trace.engine_speed[k]), float(trace.clutch_speed[k]), float(trace.wheel_speed[k])],
            "effort": [float(trace.engine_torque[k]), float(trace.clutch_torque[k]), float(trace.shaft_torque[k])]}
        if np.isfinite(trace.vehicle_speed[k]):
            yield "/vehicle/twist", ns, {"header": _header(ns, "base_link"),
                                         "twist": {"linear": {"x": float(trace.vehicle_speed[k])}}}
        if np.isfinite(trace.vehicle_accel[k]):
            yield "/vehicle/accel", ns, {"header": _header(ns, "base_link"),
                                         "accel": {"linear": {"x": float(trace.vehicle_accel[k])}}}
        yield "/driveline/status", ns, _status(ns, "plant", {
            "mode": "stick" if trace.locked[k] else "slip", "stalled": bool(trace.stalled[k]),
            "failsafe": False, "rejected_commands": 0})
        if has_reference[k]:
            values = [0.0 if not math.isfinite(v) else float(v) for v in reference[k]]
            yield REFERENCE_TOPIC, ns, {"header": _header(ns), "name": list(REFERENCE_FIELDS), "position": values}
            if np.isfinite(trace.pedal[k]):
                yield "/driver/pedal", ns, {"data": float(trace.pedal[k])}
        if has_command[k]:
            yield COMMAND_TOPIC, ns, {"header": _header(ns), "name": ["clutch", "engine"],
                                      "effort": [float(trace.clutch_demand[k]), float(trace.engine_request[k])]}
            if has_controller:
                yield "/controller/status", ns, _status(ns, "controller", {
                    "strategy": trace.strategy[k], "mode": int(trace.controller_mode[k]),
                    "region": int(trace.controller_region[k]),
                    "compute_time_us": float(trace.compute_time_us[k]),
                    "infeasible": bool(trace.infeasible[k]), "fallback": bool(trace.fallback[k]),
                    "slack_active": bool(trace.slack_active[k])})


def write_trace(trace: RunTrace, path: str | Path, *, topics: Iterable[str] | None = None,
                compression: str = "zstd", records: Mapping[str, Mapping[str, Any]] | None = None,
                log_offset_ns: int = 0) -> Path:
    """Write ``trace`` as a bag at ``path`` (a new directory); returns it.

    ``topics`` limits the topics written (all of docs/interface.md by default);
    ``records`` are MCAP metadata records (name -> key-value mapping); log
    times are the stamps plus ``log_offset_ns``.
    """
    wanted = set(topics) if topics is not None else {t.name for t in TOPICS}
    with BagWriter(path, compression=compression, chunk_interval=float("inf")) as writer:
        for record_name, record in (records or {}).items():
            writer.add_metadata(record_name, dict(record))
        for name in (t.name for t in TOPICS if t.name in wanted):
            writer.add_topic(name, topic(name).type)
        encoders = {name: encoder(topic(name).type) for name in wanted if writer.has_topic(name)}
        for name, ns, fields in trace_messages(trace):
            if name in encoders:
                writer.write(name, encoders[name](fields), log_time_ns=ns + log_offset_ns)
    return Path(path)


# ----------------------------------------------------------------------------- decoding
def stamp_of(message: Any) -> int:
    """Header stamp of a decoded message in ns (``clock`` for rosgraph_msgs/Clock)."""
    stamp = message.clock if hasattr(message, "clock") else message.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def stamped_types() -> set[str]:
    """Message types of :data:`TOPICS` whose CDR begins with a stamp (a ``Header`` or a ``Time``)."""
    result = set()
    for t in TOPICS:
        _, entries = type_store(t.type).fielddefs[full_type_name(t.type)]
        if entries and entries[0][1] in _STAMPS:
            result.add(t.type)
    return result


_STAMPS = ((Nodetype.NAME, "std_msgs/msg/Header"), (Nodetype.NAME, "builtin_interfaces/msg/Time"))
"""First fields that put a stamp at the start of a message's CDR."""


def cdr_stamp_ns(data: bytes) -> int | None:
    """The stamp at the start of a serialized stamped message (ns), or None if the bytes are too short."""
    if len(data) < 12:
        return None
    fmt = "<iI" if data[1] & 1 else ">iI"  # encapsulation: CDR_LE = 0x0001, CDR_BE = 0x0000
    sec, nanosec = struct.unpack_from(fmt, data, 4)
    return sec * 1_000_000_000 + nanosec


def status_values(message: Any, name: str) -> dict[str, str] | None:
    """Key-value pairs of the status called ``name`` in a decoded DiagnosticArray, or None."""
    for status in message.status:
        if status.name == name:
            return {kv.key: kv.value for kv in status.values}
    return None


def _flag(text: str | None) -> bool:
    return str(text).strip().lower() in ("true", "1", "yes", "on")


def _number(text: str | None, default: float = math.nan) -> float:
    try:
        return float(text) if text is not None else default
    except ValueError:
        return default


def _integer(text: str | None) -> int:
    value = _number(text)
    return int(value) if math.isfinite(value) else -1


def _mode(text: str | None) -> int:
    if text is None:
        return -1
    t = text.strip().lower()
    if t in ("slip", "0"):
        return 0
    if t in ("stick", "1"):
        return 1
    value = _number(t)
    return int(value) if math.isfinite(value) else -1


def _named(names: Sequence[str], values: Sequence[float], wanted: Sequence[str]) -> list[float]:
    index = {n: k for k, n in enumerate(names)}
    out = []
    for w in wanted:
        k = index.get(w)
        out.append(float(values[k]) if k is not None and k < len(values) else math.nan)
    return out


def _bound(entries: Mapping[int, list[tuple[str, Any]]], writers: Callable[[int], Sequence[str]]) -> dict[int, Any]:
    """Per stamp, the value of the first writer in ``writers(stamp)`` that published one, else the last to arrive."""
    chosen = {}
    for ns, values in entries.items():
        value = values[-1][1]
        if len(values) > 1:
            by_writer = {writer: v for writer, v in values}
            value = next((by_writer[w] for w in writers(ns) if w in by_writer), value)
        chosen[ns] = value
    return chosen


def _bound_writers(statuses: Mapping[int, Mapping[str, str]], key: str) -> Callable[[int], list[str]]:
    """The writers ``statuses`` name under ``key`` at the stamp after and at a stamp, then the latest before."""
    stamps = np.array(sorted(statuses), dtype=np.int64)

    def writers(ns: int) -> list[str]:
        k = int(np.searchsorted(stamps, ns, side="right"))
        around = [statuses[int(s)].get(key, "") for s in stamps[max(k - 1, 0):k + 1][::-1]]
        return [w for w in around if w]

    return writers


def _foreign(statuses: Mapping[int, Mapping[str, str]], count: str, names: str) -> dict[str, Any] | None:
    """The largest count of foreign messages and every foreign writer a node's statuses report, if they report any."""
    reported = [v for v in statuses.values() if count in v]
    if not reported:
        return None
    writers = sorted({w for v in reported for w in v.get(names, "").split(",") if w})
    return {"count": max(max(_integer(v[count]), 0) for v in reported), "writers": writers}


def load_trace(source: str | Path | BagReader, *, require: Sequence[str] = (STATE_TOPIC,),
               lock_band: float | None = None) -> RunTrace:
    """The launch recorded in a bag as a :class:`RunTrace` at the joint-state stamps.

    Raises
    ------
    MissingTopicError
        If a topic in ``require`` is absent or empty.
    BagError
        If the bag cannot be read.
    """
    reader = source if isinstance(source, BagReader) else BagReader(source)
    topics = reader.topics()
    missing = [t for t in require if t not in topics or topics[t].message_count == 0]
    if missing:
        raise MissingTopicError(reader.path, missing, [t for t, s in topics.items() if s.message_count])

    state: dict[int, list[float]] = {}
    commands_by_writer: dict[int, list[tuple[str, list[float]]]] = {}
    references_by_writer: dict[int, list[tuple[str, list[float]]]] = {}
    twist: dict[int, float] = {}
    accel: dict[int, float] = {}
    plant: Any = {}
    controller: Any = {}
    estimate: dict[int, list[float]] = {}
    estimator: dict[int, dict[str, str]] = {}
    wanted = [STATE_TOPIC, COMMAND_TOPIC, REFERENCE_TOPIC, "/vehicle/twist", "/vehicle/accel",
              "/driveline/status", "/controller/status", ESTIMATE_TOPIC, ESTIMATOR_STATUS_TOPIC]
    for name, ns, content in _contents(reader, wanted):
        if name == STATE_TOPIC:
            names, _, velocity, effort, _ = content
            state[ns] = _named(names, velocity, JOINTS) + _named(names, effort, JOINTS)
        elif name == COMMAND_TOPIC:
            commands_by_writer.setdefault(ns, []).append(
                (content[4], _named(content[0], content[3], ("clutch", "engine"))))
        elif name == REFERENCE_TOPIC:
            references_by_writer.setdefault(ns, []).append(
                (content[4], _named(content[0], content[1], REFERENCE_FIELDS)))
        elif name == ESTIMATE_TOPIC:
            names, _, velocity, effort, _ = content
            estimate[ns] = _named(names, velocity, JOINTS) + [_named(names, effort, JOINTS)[k] for k in (2, 0)]
        elif name == ESTIMATOR_STATUS_TOPIC:
            values = next((v for status, v in content if status == "estimator"), None)
            if values is not None:
                estimator[ns] = values
        elif name == "/vehicle/twist":
            twist[ns] = content
        elif name == "/vehicle/accel":
            accel[ns] = content
        else:
            wanted_status = "plant" if name == "/driveline/status" else "controller"
            values = next((v for status, v in content if status == wanted_status), None)
            if values is not None:
                (plant if name == "/driveline/status" else controller).setdefault(ns, []).append(values)

    # Of what several writers sent for one stamp, keep the bound writer's (see the module docstring).
    plant = {ns: values[-1] for ns, values in plant.items()}
    obeyed = _bound_writers(plant, "command_writer")
    command = _bound(commands_by_writer, obeyed)
    controller = _bound({ns: [(v.get("command_writer", ""), v) for v in values] for ns, values in controller.items()},
                        obeyed)
    reference = _bound(references_by_writer, _bound_writers(controller, "reference_writer"))
    stamps = np.array(sorted(state), dtype=np.int64)
    n = stamps.size
    columns = np.array([state[s] for s in stamps], dtype=float).reshape(n, 6)

    def exact(table: Mapping[int, Any], convert: Callable[[Any], Any], fill: Any, dtype: Any) -> np.ndarray:
        return np.array([convert(table[s]) if s in table else fill for s in stamps], dtype=dtype)

    commands = np.array([command.get(int(s), [math.nan, math.nan]) for s in stamps], dtype=float).reshape(n, 2)
    refs = np.full((n, len(REFERENCE_FIELDS)), math.nan)
    if reference:
        ref_stamps = np.array(sorted(reference), dtype=np.int64)
        ref_values = np.array([reference[s] for s in ref_stamps], dtype=float)
        index = np.searchsorted(ref_stamps, stamps, side="right") - 1
        valid = index >= 0
        refs[valid] = ref_values[index[valid]]

    locked = exact(plant, lambda v: _mode(v.get("mode")) == 1, False, bool) if plant else None
    stalled = exact(plant, lambda v: _flag(v.get("stalled")), False, bool)
    metadata: dict[str, Any] = {"bag": str(reader.path), "file": reader.file_path.name,
                                "truncated": reader.truncated, "problem": reader.problem,
                                "topics": {t: s.message_count for t, s in topics.items()},
                                "locked_source": "plant_status" if plant else "slip_band"}
    for record_name, record in reader.metadata.items():
        if record_name != "rosbag2":
            metadata[record_name] = parse_record(record)
    for key, statuses, count, names in (("foreign_commands", plant, "foreign_commands", "foreign_writers"),
                                        ("foreign_references", controller, "foreign_references", "")):
        found = _foreign(statuses, count, names)
        if found is not None:
            metadata[key] = found
    band = lock_band if lock_band is not None else _lock_band(metadata)
    estimated = np.array([estimate.get(int(s), [math.nan] * 5) for s in stamps], dtype=float).reshape(n, 5)
    if estimator:
        metadata["fault_times"], metadata["detected_faults"] = _fault_times(estimator)
    return RunTrace(
        time=stamps * 1e-9,
        engine_speed=columns[:, 0], clutch_speed=columns[:, 1], wheel_speed=columns[:, 2],
        engine_torque=columns[:, 3], clutch_torque=columns[:, 4], shaft_torque=columns[:, 5],
        clutch_demand=commands[:, 0], engine_request=commands[:, 1],
        reference=refs[:, 0], reference_d1=refs[:, 1], reference_d2=refs[:, 2], reference_d3=refs[:, 3],
        engine_launch_speed=refs[:, 4], pedal=refs[:, 5],
        vehicle_speed=exact(twist, float, math.nan, float), vehicle_accel=exact(accel, float, math.nan, float),
        locked=locked, stalled=stalled,
        controller_mode=exact(controller, lambda v: _mode(v.get("mode")), -1, np.int64),
        controller_region=exact(controller, lambda v: _integer(v.get("region")), -1, np.int64),
        compute_time_us=exact(controller, lambda v: _number(v.get("compute_time_us")), math.nan, float),
        infeasible=exact(controller, lambda v: _flag(v.get("infeasible")), False, bool),
        fallback=exact(controller, lambda v: _flag(v.get("fallback")), False, bool),
        slack_active=exact(controller, lambda v: _flag(v.get("slack_active")), False, bool),
        strategy=exact(controller, lambda v: v.get("strategy", ""), "", object),
        estimated_engine_speed=estimated[:, 0], estimated_clutch_speed=estimated[:, 1],
        estimated_wheel_speed=estimated[:, 2], estimated_shaft_torque=estimated[:, 3],
        estimated_engine_torque=estimated[:, 4],
        estimated_clutch_mu=exact(estimator, lambda v: _number(v.get("clutch_mu")), math.nan, float),
        sensor_fault=exact(estimator, lambda v: bool(v.get("faults")), False, bool),
        metadata=metadata, lock_band=band)


def _fault_times(statuses: Mapping[int, Mapping[str, str]]) -> tuple[dict[str, float], dict[str, str]]:
    """Channel -> detection time (s) and channel -> kind of the faults the last estimator status reports."""
    last = statuses[max(statuses)]

    def pairs(key: str) -> list[list[str]]:
        return [item.split(":", 1) for item in last.get(key, "").split(",") if ":" in item]

    return {c: _number(t) for c, t in pairs("fault_times")}, {c: kind for c, kind in pairs("faults")}


_WRITTEN_BY_ONE = (COMMAND_TOPIC, REFERENCE_TOPIC)
"""Topics whose messages name their writer in the header's ``frame_id`` (the plant and the controller obey one)."""

_FAST = {
    "sensor_msgs/msg/JointState": "joint_state",
    "geometry_msgs/msg/TwistStamped": "vector",
    "geometry_msgs/msg/AccelStamped": "vector",
    "diagnostic_msgs/msg/DiagnosticArray": "diagnostic",
}


def _contents(reader: BagReader, topics: Sequence[str]) -> Iterator[tuple[str, int, Any]]:
    """``(topic, stamp_ns, content)`` of the trace topics: ``(names, position, velocity, effort)`` for joint
    states, ``linear.x`` for twist and accel, ``[(status name, {key: value})]`` for diagnostics.

    The contract types are unpacked directly (:mod:`clutch_ros.bag.cdr`); any other type recorded on
    these topics goes through the schema-driven decoder.
    """
    for message in reader.messages(topics):
        kind = _FAST.get(message.type)
        try:
            if kind == "joint_state":
                ns, names, position, velocity, effort = cdr.joint_state(message.data)
                writer = cdr.frame_id(message.data) if message.topic in _WRITTEN_BY_ONE else ""
                yield message.topic, ns, (names, position, velocity, effort, writer)
            elif kind == "vector":
                yield (message.topic, *cdr.vector_stamped(message.data))
            elif kind == "diagnostic":
                yield (message.topic, *cdr.diagnostic_array(message.data))
            else:
                yield message.topic, *_generic(reader, message)
        except cdr.CdrError as exc:
            raise CorruptBagError(f"a {message.type} message on {message.topic} at log time "
                                  f"{message.log_time_ns} ns cannot be read: {exc}") from None


def _generic(reader: BagReader, message: Any) -> tuple[int, Any]:
    msg = reader.decode(message)
    ns = stamp_of(msg)
    if hasattr(msg, "status"):
        return ns, [(s.name, {kv.key: kv.value for kv in s.values}) for s in msg.status]
    if hasattr(msg, "twist"):
        return ns, float(msg.twist.linear.x)
    if hasattr(msg, "accel"):
        return ns, float(msg.accel.linear.x)
    return ns, (list(msg.name), list(msg.position), list(msg.velocity), list(msg.effort), msg.header.frame_id)


def _lock_band(metadata: Mapping[str, Any]) -> float:
    """The controller's ``lock_band`` from the recorded parameters, else the default."""
    parameters = metadata.get(RUN_RECORD, {}).get("parameters") or {}
    if not isinstance(parameters, Mapping):
        return DEFAULT_LOCK_BAND
    controller = parameters.get("/controller", parameters.get("controller", {}))
    try:
        value = float(controller.get("lock_band", DEFAULT_LOCK_BAND))
    except (AttributeError, TypeError, ValueError):
        return DEFAULT_LOCK_BAND
    return value if math.isfinite(value) and value > 0 else DEFAULT_LOCK_BAND


def recover_bag(source: str | Path | BagReader, destination: str | Path) -> Path:
    """Copy every readable message of ``source`` (for example a bag whose recorder was killed) into a new,
    complete bag at ``destination``, with the same topics, schemas, QoS and metadata records."""
    import yaml

    reader = source if isinstance(source, BagReader) else BagReader(source)
    with BagWriter(destination, chunk_interval=float("inf")) as writer:
        for name, record in reader.metadata.items():
            if name != "rosbag2":
                writer.add_metadata(name, record)
        for _, channel in sorted(reader.channels.items()):
            schema = reader.schemas.get(channel.schema_id)
            if schema is None:
                continue
            try:
                profiles = yaml.safe_load(channel.metadata.get("offered_qos_profiles", "")) or None
            except yaml.YAMLError:
                profiles = None
            writer.add_topic(channel.topic, schema.name, qos_profiles=profiles,
                             definition=schema.data.decode("utf-8"),
                             rihs01=channel.metadata.get("topic_type_hash") or None)
        for message in reader.messages():
            writer.write(message.topic, message.data, log_time_ns=message.log_time_ns,
                         publish_time_ns=message.publish_time_ns)
    return Path(destination)

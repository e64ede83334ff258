"""Building a controller away from the control path, for a switch of strategy on a running stack.

A strategy switch has three stages, as a ros2_control controller is loaded,
configured and activated: the new controller is built and warmed up (its
locator arrays, solver workspaces and a first step) while the running one keeps
answering states; the caller polls :meth:`StrategyLoader.poll` between two
samples; and the ready controller is handed to the supervisor, which blends it
in (:meth:`~clutch_ros.control.supervisor.Supervisor.switch`).

The work runs in a thread of its own. Strategies whose construction may build a
partition locator, seconds to a minute of CPU (:data:`PROCESS_BUILT`), are
built in a child process (``python -m clutch_ros.control.loader``), niced and
under the normal scheduler, and come back pickled, so that their CPU time is
not taken from the thread that answers states; this process only unpickles
the controller and gives it its first step. That work holds the interpreter
lock, so (1) the strategy modules are best imported, and the explicit MPC's
compiled lookup loaded, before the node spins (:func:`preload`): the first
call of a numba function in a process sets up numba's compiler, 2-5 s with the
lock held; (2) the controller comes back with its arrays out of band (pickle
protocol 5), read from the pipe into their own buffers while the lock is free,
so that unpickling takes a fraction of a millisecond instead of 7-70 ms for the
34 MB of the packaged partition's locator; (3) while a build runs here the
interpreter switches threads every :data:`BUILD_SWITCH_INTERVAL` s; and (4) the
build thread keeps the scheduling policy it inherited: lowered under a
real-time control thread, it would be preempted by any other process while
holding the lock the control thread waits for (priority inversion). The child
process runs niced under the normal scheduler.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Collection, Iterator, Mapping
from dataclasses import dataclass
from typing import IO, Any

import numpy as np

from clutch_ros.control.base import STRATEGIES, Controller, controller_class, make_controller
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Measurement, ReferenceSample

__all__ = ["PROCESS_BUILT", "BuildResult", "StrategyLoader", "build_in_process", "preload"]

PROCESS_BUILT = frozenset({"empc", "mpc"})
"""Strategies built in a child process: constructing them may build (or load) an explicit-MPC locator,
or set up a solver, seconds of CPU."""

BUILD_SWITCH_INTERVAL = 0.0005
"""The interpreter's thread switch interval (s) while a build runs in this process (Python's default is 5 ms).

A state callback that has to wait for the interpreter lock held by the build
thread (an import, unpickling, the first step) then waits a fraction of a
millisecond instead of up to 5 ms at each of its acquisitions."""

BUILD_NICE = 10
"""Niceness of a child process that builds a controller."""


@dataclass(frozen=True)
class BuildResult:
    """A finished build: the controller, or the reason it could not be built.

    Attributes
    ----------
    strategy : str
        The strategy asked for.
    controller : Controller or None
        The built and warmed-up controller (reset after its first step); None on failure.
    error : str
        Why the build failed (the exception's type and message); empty on success.
    build_s : float
        Wall time from the request to the ready controller, in s.
    """

    strategy: str
    controller: Controller | None
    error: str
    build_s: float


def preload(strategies: Collection[str] | None = None) -> float:
    """Import the modules of ``strategies`` (default: every strategy); return the seconds it took.

    Imports hold the interpreter lock for seconds (the explicit MPC's brings
    numba), and so does the first call of a numba function in a process: with
    ``empc`` among ``strategies`` its compiled lookup is loaded here too
    (:func:`~clutch_ros.mpc.kernel.load_lookup`; compiled and written to numba's
    disk cache the first time, about 12 s on the development machine). Done
    before a node spins, they take nothing from its control path.
    """
    start = time.monotonic()
    names = list(STRATEGIES if strategies is None else strategies)
    for name in names:
        controller_class(name)
    if "empc" in names:
        from clutch_ros.mpc.kernel import load_lookup

        load_lookup()  # numba's compiler set up and the lookup's code loaded (compiled once if not on disk)
    return time.monotonic() - start


@contextlib.contextmanager
def _normal_policy_here() -> Iterator[None]:
    """Run the block with the calling thread under SCHED_OTHER (a child process started in it inherits that)."""
    try:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    except (AttributeError, OSError):
        yield
        return
    _normal_scheduler()
    try:
        yield
    finally:
        if policy != os.SCHED_OTHER:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, policy, param)


def _normal_scheduler() -> None:
    """Put the calling thread under SCHED_OTHER: a build must never preempt the control path."""
    with contextlib.suppress(AttributeError, OSError):
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def build_in_process(strategy: str, plant: DrivelineParams, options: Mapping[str, Any],
                     started: Callable[[subprocess.Popen[bytes]], None] | None = None) -> Controller:
    """Build ``strategy`` in a child process and return the unpickled controller.

    ``started`` is given the child's handle once the request is written to it,
    and runs while the child builds (a superseded build can be ended with the handle).

    Raises
    ------
    RuntimeError
        The child failed or was ended; the message is the child's exception (type and text).
    """
    request = pickle.dumps((strategy, plant, dict(options)))
    # The child leaves any real-time policy it inherits, and is niced, before its first import.
    start = ("import os, runpy\n"
             "try:\n"
             "    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))\n"
             f"    os.nice({BUILD_NICE})\n"
             "except OSError:\n"
             "    pass\n"
             "runpy.run_module('clutch_ros.control.loader', run_name='__main__')\n")
    with tempfile.TemporaryFile() as err, _normal_policy_here():
        proc = subprocess.Popen([sys.executable, "-c", start], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=err)
        assert proc.stdin is not None and proc.stdout is not None
        proc.stdin.write(request)
        proc.stdin.close()
        if started is not None:
            started(proc)
        try:
            reply = _read_reply(proc.stdout)
        finally:
            proc.stdout.close()
            proc.wait()
        if proc.returncode != 0 or reply is None:
            err.seek(0)
            text = err.read().decode(errors="replace").strip().splitlines()
            raise RuntimeError(text[-1] if text else f"build process exited with code {proc.returncode}")
    status, payload = reply
    if status != "ok":
        raise RuntimeError(payload)
    controller: Controller = payload
    return controller


_COUNT = struct.Struct("<Q")


def _write_reply(out: IO[bytes], reply: object) -> None:
    """Write ``reply`` pickled with its large buffers (numpy arrays) out of band: the sizes, the pickle, the buffers."""
    buffers: list[pickle.PickleBuffer] = []
    data = pickle.dumps(reply, protocol=5, buffer_callback=buffers.append)
    raws = [b.raw() for b in buffers]
    out.write(_COUNT.pack(len(raws)) + b"".join(_COUNT.pack(n) for n in (len(data), *(r.nbytes for r in raws))))
    out.write(data)
    for raw in raws:
        out.write(raw)
    out.flush()


def _read_reply(stream: IO[bytes]) -> Any:
    """The reply :func:`_write_reply` wrote, or None when the stream ends first.

    Each buffer is read straight into an array of its own (the reads run with
    the interpreter lock released), so the arrays come back writable and
    unpickling only builds the objects around them.
    """
    head = stream.read(_COUNT.size)
    if len(head) < _COUNT.size:
        return None
    (count,) = _COUNT.unpack(head)
    sizes_raw = stream.read(_COUNT.size * (count + 1))
    if len(sizes_raw) < _COUNT.size * (count + 1):
        return None
    size, *sizes = struct.unpack(f"<{count + 1}Q", sizes_raw)
    data = stream.read(size)
    if len(data) < size:
        return None
    buffers = []
    for n in sizes:
        buffer = np.empty(n, dtype=np.uint8)
        view, done = memoryview(buffer), 0
        while done < n:
            got = stream.readinto(view[done:])  # type: ignore[attr-defined]
            if not got:
                return None
            done += got
        buffers.append(buffer)
    return pickle.loads(data, buffers=buffers)


class StrategyLoader:
    """Builds one strategy at a time in the background; a new request supersedes a pending one.

    Parameters
    ----------
    build : callable, optional
        ``build(strategy, plant, options) -> Controller`` for the thread builds;
        default :func:`~clutch_ros.control.base.make_controller`.
    process_built : collection of str
        Strategies built in a child process instead (default :data:`PROCESS_BUILT`).
    """

    def __init__(self, *, build: Callable[[str, DrivelineParams, Mapping[str, Any]], Controller] | None = None,
                 process_built: frozenset[str] = PROCESS_BUILT) -> None:
        self._build = build or (lambda name, plant, options: make_controller(name, plant, options))
        self.process_built = process_built
        self._lock = threading.Lock()
        self._generation = 0
        self._pending = ""
        self._result: BuildResult | None = None
        self._child: subprocess.Popen[bytes] | None = None

    @property
    def pending(self) -> str:
        """The strategy being built, or ``""``."""
        with self._lock:
            return self._pending

    def start(self, strategy: str, plant: DrivelineParams, options: Mapping[str, Any],
              warm_input: tuple[Measurement, ReferenceSample] | None = None) -> None:
        """Build ``strategy`` in the background; a build still pending is abandoned.

        ``warm_input``, the last state and reference the running controller
        answered, gives the new controller a first step before it is handed over
        (it is reset afterwards).
        """
        with self._lock:
            self._generation += 1
            generation = self._generation
            self._pending = strategy
            self._result = None
            self._end_child()
        thread = threading.Thread(target=self._work, name=f"build-{strategy}", daemon=True,
                                  args=(generation, strategy, plant, dict(options), warm_input))
        thread.start()

    def cancel(self) -> None:
        """Abandon the pending build (its result is dropped when it arrives)."""
        with self._lock:
            self._generation += 1
            self._pending = ""
            self._result = None
            self._end_child()

    def _end_child(self) -> None:
        """End the child process of a superseded build (called with the lock held)."""
        if self._child is not None and self._child.poll() is None:
            self._child.kill()
        self._child = None

    def _started(self, generation: int, proc: subprocess.Popen[bytes], strategy: str) -> None:
        with self._lock:
            if generation != self._generation:
                proc.kill()
                return
            self._child = proc
        controller_class(strategy)  # the module the controller is unpickled from (imported already if preloaded)

    def poll(self) -> BuildResult | None:
        """The finished build, once (None while building or when nothing was asked)."""
        with self._lock:
            result, self._result = self._result, None
            if result is not None:
                self._pending = ""
            return result

    def _work(self, generation: int, strategy: str, plant: DrivelineParams, options: dict[str, Any],
              warm_input: tuple[Measurement, ReferenceSample] | None) -> None:
        with _SWITCH_INTERVAL:
            self._build_one(generation, strategy, plant, options, warm_input)

    def _build_one(self, generation: int, strategy: str, plant: DrivelineParams, options: dict[str, Any],
                   warm_input: tuple[Measurement, ReferenceSample] | None) -> None:
        start = time.monotonic()
        controller: Controller | None = None
        error = ""
        try:
            if strategy in self.process_built:
                controller = build_in_process(strategy, plant, options,
                                              started=lambda proc: self._started(generation, proc, strategy))
            else:
                controller = self._build(strategy, plant, options)
            if warm_input is not None:
                controller.step(*warm_input)
            controller.reset()
        except Exception as exc:  # whatever the build raises is the reason reported
            controller, error = None, f"{type(exc).__name__}: {exc}"
        result = BuildResult(strategy, controller, error, time.monotonic() - start)
        with self._lock:
            if generation == self._generation:
                self._result = result
                self._child = None


class _ShortSwitchInterval:
    """Holds the interpreter's switch interval at :data:`BUILD_SWITCH_INTERVAL` while any build thread runs."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._active = 0
        self._saved = sys.getswitchinterval()

    def __enter__(self) -> None:
        with self._lock:
            if self._active == 0:
                self._saved = sys.getswitchinterval()
                sys.setswitchinterval(BUILD_SWITCH_INTERVAL)
            self._active += 1

    def __exit__(self, *exc: object) -> None:
        with self._lock:
            self._active -= 1
            if self._active == 0:
                sys.setswitchinterval(self._saved)


_SWITCH_INTERVAL = _ShortSwitchInterval()


def _child() -> int:
    """Build the controller asked for on stdin and write it, pickled, to stdout (started niced, SCHED_OTHER)."""
    strategy, plant, options = pickle.loads(sys.stdin.buffer.read())
    try:
        reply: tuple[str, object] = ("ok", make_controller(strategy, plant, options))
        pickle.dumps(reply, protocol=5, buffer_callback=lambda _: None)  # fails here, not half written
    except Exception as exc:  # sent back as the reason
        reply = ("error", f"{type(exc).__name__}: {exc}")
    _write_reply(sys.stdout.buffer, reply)
    return 0


if __name__ == "__main__":
    sys.exit(_child())

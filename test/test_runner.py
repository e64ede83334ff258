"""The process-level helpers every node's main() uses: scheduling policy and the frozen heap."""

import gc
import os
import subprocess
import sys
import textwrap

import pytest

from clutch_ros.ros.runner import freeze_heap


def test_freeze_heap_leaves_nothing_for_a_full_collection_to_walk():
    junk = [[i] for i in range(10_000)]
    freeze_heap()
    try:
        assert gc.get_freeze_count() >= len(junk)
        assert len(gc.get_objects(generation=2)) < 1000
    finally:
        gc.unfreeze()


def _can_use_fifo() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (PermissionError, OSError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


@pytest.mark.skipif(not _can_use_fifo(), reason="this machine does not allow SCHED_FIFO")
def test_every_thread_goes_real_time_and_back():
    script = textwrap.dedent("""
        import os, threading, time
        from clutch_ros.ros.runner import lower_priority, raise_priority

        class Log:
            def info(self, text): print("info", text)
            def warning(self, text): print("warning", text)

        class Node:
            def get_logger(self): return Log()

        stop = threading.Event()
        worker = threading.Thread(target=stop.wait)
        worker.start()
        def policies():
            return sorted({os.sched_getscheduler(int(t)) for t in os.listdir("/proc/self/task")})
        raise_priority(Node(), 10)
        print("raised", policies())
        lower_priority()
        print("lowered", policies())
        stop.set()
        worker.join()
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert f"raised [{os.SCHED_FIFO}]" in run.stdout, run.stdout
    assert f"lowered [{os.SCHED_OTHER}]" in run.stdout, run.stdout

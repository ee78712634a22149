"""The real-time loop's process set-up: other threads reniced, the loop thread untouched.

Run in a child process: a niceness cannot be lowered again without privileges.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("rclpy")

CHILD = textwrap.dedent("""
    import json, os, threading
    from fso_ros.ros.realtime import renice_other_threads

    started, stop = threading.Event(), threading.Event()
    tids = []

    def worker():
        tids.append(threading.get_native_id())
        started.set()
        stop.wait()

    threads = [threading.Thread(target=worker) for _ in range(3)]
    for t in threads:
        t.start()
    started.wait()
    while len(tids) < 3:
        pass
    base = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    changed = renice_other_threads(7)
    out = {"base": base, "changed": changed, "workers": [os.getpriority(os.PRIO_PROCESS, t) for t in tids],
           "main": os.getpriority(os.PRIO_PROCESS, threading.get_native_id()),
           "again": renice_other_threads(3),  # never lowers what is already higher
           "workers_after": [os.getpriority(os.PRIO_PROCESS, t) for t in tids]}
    stop.set()
    for t in threads:
        t.join()
    print(json.dumps(out))
""")


def test_renice_other_threads_spares_the_calling_thread() -> None:
    proc = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["changed"] >= 3  # the three workers (and whatever threads the imports started)
    expected = max(out["base"], 7)  # the test itself may run niced
    assert out["workers"] == [expected] * 3
    assert out["main"] == out["base"]
    assert out["workers_after"] == [expected] * 3


def test_report_file_only_moves_forward(tmp_path) -> None:
    # A progress report made before the final one but written after it (the writer thread lagging)
    # must not replace the final report.
    import time

    from fso_ros.ros.report import ReportWriter

    path = tmp_path / "node.json"
    writer = ReportWriter(path)
    made_earlier = writer._number()  # a progress report's number, taken when its text was made
    writer.write('{"final": true}')
    writer._write_if_newer(made_earlier, '{"final": false}')
    assert path.read_text() == '{"final": true}'
    writer.submit('{"progress": 1}')  # newer than the final one: written by the thread
    deadline = time.monotonic() + 5.0
    while path.read_text() != '{"progress": 1}' and time.monotonic() < deadline:
        time.sleep(0.01)
    assert path.read_text() == '{"progress": 1}'
    assert not (tmp_path / "node.json.tmp").exists()

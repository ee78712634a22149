"""Recovery of bags whose recording was killed or whose MCAP was cut."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np
import pytest
from bag_helpers import TOPICS, assert_matches, expected_prefix, file_layout
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from fso_ros.bag import loss_window, read_bag, recover_bag
from fso_ros.errors import BagError

REPO_ROOT = Path(__file__).resolve().parents[2]

# Writes the deterministic sequence of bag_helpers.message forever (fast for the first
# 60,000 messages, then throttled) and prints how many messages write() has returned for.
_CHILD = """
import sys, time
sys.path.insert(0, sys.argv[2])
from bag_helpers import TOPICS, message
from fso_ros.bag import BagWriter
writer = BagWriter(sys.argv[1])
for topic in TOPICS:
    writer.add_topic(topic)
i = 0
while True:
    writer.write(*message(i))
    i += 1
    if i % 1000 == 0:
        print(i, flush=True)
        if i >= 60_000:
            time.sleep(0.002)
"""


def _rosbags_counts(directory: Path) -> dict[str, int]:
    typestore = get_typestore(Stores.ROS2_JAZZY)
    counts = {t: 0 for t in TOPICS}
    with Reader(directory) as reader:
        for connection, _t, raw in reader.messages():
            typestore.deserialize_cdr(raw, connection.msgtype)
            counts[connection.topic] += 1
    return counts


def _assert_prefix(directory: Path, total: int, *, all_topics: bool = True) -> None:
    """The bag holds exactly the first ``total`` messages of the sequence."""
    data = read_bag(directory)
    assert data.message_count == total
    expected = expected_prefix(total)
    if not all_topics:  # a file cut inside its channel records keeps only some topics
        assert set(data.topics) <= set(TOPICS)
        assert all(expected.counts()[t] == 0 for t in set(TOPICS) - set(data.topics))
        fields = ("log_time_ns", "publish_time_ns", "values")
        expected = type(expected)(*({t: getattr(expected, f)[t] for t in data.topics} for f in fields))
    assert_matches(data.topics, expected)


def _messages_in_chunks_before(path: Path, cut: int) -> int:
    """Messages of the chunks of a finished file that lie entirely before byte ``cut``."""
    return sum(c.messages for c in file_layout(path).chunks if c.offset + c.length <= cut)


def _first_channel_end(path: Path) -> int:
    raw = path.read_bytes()
    at = 8  # after the magic: the header, the schema, then the first channel record
    for opcode in (0x01, 0x03, 0x04):  # Header, Schema, Channel
        assert raw[at] == opcode
        at += 9 + int.from_bytes(raw[at + 1 : at + 9], "little")
    return at


@pytest.mark.parametrize("cut,topics", [(7, None), (30, None), (80, None), (150, None), (720, 1), (-1, 3)])
def test_cut_before_the_first_chunk(finished: tuple[Path, int], tmp_path: Path, cut: int,
                                    topics: int | None) -> None:
    # The fixture's layout: header to byte 40, schema to 102, three channel records (~520 bytes each),
    # then the first chunk (cut -1: there). Nothing to recover before the first complete channel record.
    assert _first_channel_end(finished[0] / "fin_0.mcap") in range(150, 720)
    bag = tmp_path / "b"
    shutil.copytree(finished[0], bag)
    path = bag / "fin_0.mcap"
    if cut == -1:
        cut = file_layout(path).chunks[0].offset
    path.write_bytes(path.read_bytes()[:cut])
    before = sorted(p.name for p in bag.iterdir())
    if topics is None:
        with pytest.raises(BagError, match="cannot be recovered") as exc:
            recover_bag(bag)
        assert "\n" not in str(exc.value)
        assert sorted(p.name for p in bag.iterdir()) == before and path.stat().st_size == cut
        return
    report = recover_bag(bag)
    assert report.total == 0 and len(report.messages_recovered) == topics
    assert len(read_bag(bag).topics) == topics


def test_sigkill_mid_write_then_recover(tmp_path: Path) -> None:
    bag = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(bag), str(Path(__file__).parent)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=REPO_ROOT,
        env=dict(
            os.environ,
            PYTHONPATH=str(REPO_ROOT),
            ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
            ROS_DOMAIN_ID="98",
        ),
    )
    watchdog = threading.Timer(120, proc.kill)  # a hung child ends the loop below
    watchdog.start()
    written = 0
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            written = int(line)
            if written >= 62_000:
                break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        watchdog.cancel()
    assert proc.returncode == -signal.SIGKILL
    assert written >= 62_000
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(BagError, match="no metadata.yaml"):
        read_bag(bag)

    report = recover_bag(bag)
    assert report.action == "rebuilt"
    assert report.total >= written - loss_window()
    assert report.total == sum(report.messages_recovered.values())
    assert set(report.messages_recovered) == set(TOPICS)
    assert "lost" in report.lost_window_note
    assert report.original_path is not None and report.original_path.is_file()
    _assert_prefix(bag, report.total)
    assert _rosbags_counts(bag) == report.messages_recovered
    # recovering again is a no-op
    again = recover_bag(bag)
    assert again.action == "none" and again.total == report.total


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    from bag_helpers import write_bag

    directory = tmp_path_factory.mktemp("finished") / "fin"
    write_bag(directory, 4_000, chunk_size=2048)
    return directory, (directory / "fin_0.mcap").stat().st_size


def test_recover_complete_bag_is_noop(finished: tuple[Path, int], tmp_path: Path) -> None:
    bag = tmp_path / "b"
    shutil.copytree(finished[0], bag)
    before = (bag / "fin_0.mcap").read_bytes()
    report = recover_bag(bag)
    assert report.action == "none"
    assert report.total == 4_000
    assert report.messages_recovered == expected_prefix(4_000).counts()
    assert (bag / "fin_0.mcap").read_bytes() == before
    assert sorted(p.name for p in bag.iterdir()) == ["fin_0.mcap", "metadata.yaml"]


def test_recover_complete_mcap_without_metadata(finished: tuple[Path, int], tmp_path: Path) -> None:
    bag = tmp_path / "b"
    shutil.copytree(finished[0], bag)
    (bag / "metadata.yaml").unlink()
    report = recover_bag(bag)
    assert report.action == "metadata"
    assert report.total == 4_000
    _assert_prefix(bag, 4_000)
    assert _rosbags_counts(bag) == expected_prefix(4_000).counts()


def test_cut_file_with_trailing_garbage(finished: tuple[Path, int], tmp_path: Path) -> None:
    bag = tmp_path / "b"
    shutil.copytree(finished[0], bag)
    path = bag / "fin_0.mcap"
    raw = path.read_bytes()
    rng = np.random.default_rng(7)
    path.write_bytes(raw[: len(raw) // 2] + rng.integers(0, 256, 5_000, dtype=np.uint8).tobytes())
    (bag / "metadata.yaml").unlink()
    report = recover_bag(bag)
    assert report.action == "rebuilt"
    assert 0 < report.total < 4_000
    _assert_prefix(bag, report.total)
    assert report.original_path is not None
    assert report.original_path.read_bytes() == path.with_name("fin_0.mcap.orig").read_bytes()


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fraction=st.floats(min_value=0.0, max_value=1.0, exclude_max=True))
def test_truncation_at_random_offsets(finished: tuple[Path, int], fraction: float) -> None:
    source, size = finished
    cut = int(fraction * size)
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "b"
        shutil.copytree(source, bag)
        path = bag / "fin_0.mcap"
        with open(path, "r+b") as stream:
            stream.truncate(cut)
        with pytest.raises(BagError):
            read_bag(bag)
        try:
            report = recover_bag(bag)
        except BagError as exc:
            assert "\n" not in str(exc)
            # only a file cut before the end of its first channel record has nothing to recover
            assert cut < _first_channel_end(source / "fin_0.mcap"), (cut, str(exc))
            return
        assert report.action == "rebuilt"
        # exactly the messages of the chunks complete before the cut survive
        assert report.total == _messages_in_chunks_before(source / "fin_0.mcap", cut)
        _assert_prefix(bag, report.total, all_topics=False)
        assert report.bytes_kept <= cut
        if report.messages_recovered:
            counts = _rosbags_counts(bag)
            assert {t: counts[t] for t in report.messages_recovered} == report.messages_recovered

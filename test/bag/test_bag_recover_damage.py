"""Recovery of damaged bags: every chunk whose CRC verifies is kept, names are checked, the original is safe.

The fixture is a finished bag of 4,000 messages over three topics in 2 KiB chunks (84 chunks
of 48 messages, after the header, schema and channel records). Every test damages a copy and checks exact
counts, byte ranges and values against the deterministic sequence of ``bag_helpers``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.records import Channel, Header, Schema
from bag_helpers import TOPICS, FullAfter, Layout, assert_matches, expected_prefix, file_layout, write_bag

from fso_ros.bag import _mcap, read_bag, recover_bag
from fso_ros.bag import writer as writer_module
from fso_ros.errors import BagError

N = 4_000


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("damage") / "fin"
    write_bag(directory, N, chunk_size=2048)
    return directory


@pytest.fixture(scope="module")
def layout(finished: Path) -> Layout:
    return file_layout(finished / "fin_0.mcap")


def _copy(finished: Path, tmp_path: Path, flips: dict[int, int] | None = None, cut: int | None = None,
          metadata: bool = True) -> tuple[Path, Path, bytes]:
    bag = tmp_path / "b"
    shutil.copytree(finished, bag)
    path = bag / "fin_0.mcap"
    raw = bytearray(path.read_bytes())
    for offset, mask in (flips or {}).items():
        raw[offset] ^= mask
    if cut is not None:
        del raw[cut:]
    path.write_bytes(bytes(raw))
    if not metadata:
        (bag / "metadata.yaml").unlink()
    return bag, path, bytes(raw)


def _listing(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


def test_flip_at_byte_84_keeps_every_message(finished: Path, layout: Layout, tmp_path: Path) -> None:
    # Byte 84 lies in the schema record (bytes 40..102): the case that kept 0 of 4,000 messages.
    bag, path, damaged = _copy(finished, tmp_path, {84: 0x01})
    with pytest.raises(BagError):
        read_bag(bag)
    report = recover_bag(bag)
    assert report.action == "rebuilt"
    assert report.total == N and report.messages_recovered == expected_prefix(N).counts()
    assert report.messages_dropped == {t: 0 for t in TOPICS}
    assert [(s.offset, s.end) for s in report.skipped] == [(40, 102)]  # the schema, up to the first channel
    assert_matches(read_bag(bag).topics, expected_prefix(N))
    assert report.original_path is not None and report.original_path.read_bytes() == damaged


@pytest.mark.parametrize("offset", [0, 3, 8, 10, 11, 30, 41, 60, 101, 102, 103, 140, 300, 588, 1076, 1200, 1500,
                                    1600, -1])
def test_any_flip_before_the_first_chunk_keeps_every_message(finished: Path, layout: Layout,
                                                             offset: int, tmp_path: Path) -> None:
    # Magic, header, schema and channel records: the summary's CRC-checked copies restore the names.
    first_chunk = layout.chunks[0].offset
    if offset == -1 or offset >= first_chunk:
        offset = first_chunk - 1  # the last byte before the first chunk
    for mask in (0x01, 0x80):
        bag, _, _ = _copy(finished, tmp_path / f"m{mask}", {offset: mask})
        report = recover_bag(bag)
        assert report.total == N, (offset, mask, report)
        assert_matches(read_bag(bag).topics, expected_prefix(N))


def _topic_offset(raw: bytes, name: bytes) -> int:
    at = raw.find(name)
    assert at > 0
    return at


def test_flipped_topic_name_is_repaired_from_the_summary(finished: Path, tmp_path: Path) -> None:
    raw = (finished / "fin_0.mcap").read_bytes()
    at = _topic_offset(raw, b"/fso/control") + len("/fso/contr")  # 'o' -> 'n': /fso/contrnl
    bag, _, _ = _copy(finished, tmp_path, {at: 0x01})
    report = recover_bag(bag)
    assert report.total == N
    assert set(report.messages_recovered) == set(TOPICS)
    assert any("'/fso/contrnl'" in n and "'/fso/control'" in n for n in report.notes), report.notes
    assert set(read_bag(bag).topics) == set(TOPICS)


@pytest.mark.parametrize("metadata", [True, False], ids=["with-metadata.yaml", "killed-recorder"])
def test_flipped_topic_name_without_summary_is_refused_untouched(finished: Path, layout: Layout,
                                                                  tmp_path: Path, metadata: bool) -> None:
    # Cut after chunk 10 (no summary): the channel record's own CRC (fso_ros_crc32) exposes the name.
    raw = (finished / "fin_0.mcap").read_bytes()
    at = _topic_offset(raw, b"/fso/power") + 6  # /fso/power -> /fso/pnwer
    cut = layout.chunks[10].offset
    bag, path, damaged = _copy(finished, tmp_path, {at: 0x01}, cut=cut, metadata=metadata)
    before = _listing(bag)
    with pytest.raises(BagError) as exc:
        recover_bag(bag)
    message = str(exc.value)
    assert "\n" not in message and exc.value.exit_code == 5
    assert "it says '/fso/pnwer'" in message and "fails its CRC" in message and "left untouched" in message
    assert path.read_bytes() == damaged and _listing(bag) == before


def _foreign_cut_file(finished: Path, layout: Layout, topics: tuple[str, ...]) -> bytes:
    """The first 10 chunks of the fixture behind channel records without our CRC key (another writer)."""
    raw = (finished / "fin_0.mcap").read_bytes()
    head = _mcap.MAGIC + _mcap.record_bytes(Header("ros2", "another writer"))
    head += _mcap.record_bytes(Schema(id=1, data=b"float64 data", encoding="ros2msg", name="std_msgs/msg/Float64"))
    for i, topic in enumerate(topics):
        head += _mcap.record_bytes(Channel(id=i + 1, topic=topic, message_encoding="cdr",
                                           metadata={"offered_qos_profiles": ""}, schema_id=1))
    return head + raw[layout.chunks[0].offset : layout.chunks[10].offset]


def test_foreign_channel_names_are_checked_against_metadata_yaml(finished: Path, layout: Layout,
                                                                 tmp_path: Path) -> None:
    bag, path, _ = _copy(finished, tmp_path / "good")
    path.write_bytes(_foreign_cut_file(finished, layout, TOPICS))
    report = recover_bag(bag)
    assert report.total == 480 and report.messages_recovered == expected_prefix(480).counts()
    assert_matches(read_bag(bag).topics, expected_prefix(480))

    bag, path, _ = _copy(finished, tmp_path / "bad")
    damaged = _foreign_cut_file(finished, layout, ("/fso/error", "/fso/control", "/fso/pnwer"))
    path.write_bytes(damaged)
    with pytest.raises(BagError) as exc:
        recover_bag(bag)
    message = str(exc.value)
    assert "'/fso/pnwer'" in message and "metadata.yaml does not list it" in message and "\n" not in message
    assert path.read_bytes() == damaged and _listing(bag) == ["fin_0.mcap", "metadata.yaml"]


def test_cut_bag_keeps_the_chunks_before_the_cut(finished: Path, layout: Layout, tmp_path: Path) -> None:
    cut = layout.chunks[10].offset + 100  # inside chunk 10
    bag, _, _ = _copy(finished, tmp_path, cut=cut, metadata=False)
    report = recover_bag(bag)
    kept = sum(c.messages for c in layout.chunks[:10])
    assert kept == 480
    assert report.total == kept and report.skipped == ()
    assert report.messages_dropped is None  # nothing in a cut file says how many it held
    assert report.stop_reason is not None and f"byte {layout.chunks[10].offset}" in report.stop_reason
    assert_matches(read_bag(bag).topics, expected_prefix(kept))


def test_damaged_chunk_is_skipped_and_counted(finished: Path, layout: Layout, tmp_path: Path) -> None:
    chunk = layout.chunks[20]
    bag, _, _ = _copy(finished, tmp_path, {chunk.offset + 500: 0x10})  # inside its records
    report = recover_bag(bag)
    lost = layout.chunks[20]
    assert report.total == N - lost.messages == N - 48
    dropped = {t: int((lost.channel_id == i + 1).sum()) for i, t in enumerate(TOPICS)}
    assert report.messages_dropped == dropped and sum(dropped.values()) == 48
    assert len(report.skipped) == 1
    skipped = report.skipped[0]
    assert skipped.offset == chunk.offset and skipped.reason == "chunk CRC mismatch"
    assert skipped.end == layout.chunks[21].offset  # its message indexes are skipped with it
    data = read_bag(bag)
    keep = np.ones(N, dtype=bool)
    keep[20 * 48 : 21 * 48] = False  # messages 960..1007 were in chunk 20
    for i, topic in enumerate(TOPICS):
        sequence = np.arange(N)[keep]
        wanted = [k for k in sequence if k % 3 == i]
        expected = expected_prefix(N)
        index = {k: j for j, k in enumerate(range(i, N, 3))}
        np.testing.assert_array_equal(data.topics[topic].values, expected.values[topic][[index[k] for k in wanted]])


@pytest.mark.parametrize("where,mask", [(0, 0x01), (0, 0x80), (3, 0x01), (9 + 1, 0x40), (9 + 8, 0x01)],
                         ids=["opcode", "opcode-high", "length", "start-time", "end-time"])
def test_chunk_with_damaged_header_is_kept(finished: Path, layout: Layout, tmp_path: Path,
                                           where: int, mask: int) -> None:
    # The CRC covers the records, not the chunk's opcode, length or time range: they are kept.
    chunk = layout.chunks[5]
    bag, _, _ = _copy(finished, tmp_path, {chunk.offset + where: mask})
    report = recover_bag(bag)
    assert report.total == N, report
    assert_matches(read_bag(bag).topics, expected_prefix(N))


def test_damaged_message_index_loses_nothing(finished: Path, layout: Layout, tmp_path: Path) -> None:
    chunk = layout.chunks[7]
    bag, _, _ = _copy(finished, tmp_path, {chunk.offset + chunk.length + 12: 0x01})  # its first index's length
    report = recover_bag(bag)
    assert report.total == N
    assert_matches(read_bag(bag).topics, expected_prefix(N))


def test_out_dir_leaves_the_original_untouched(finished: Path, layout: Layout, tmp_path: Path) -> None:
    bag, path, damaged = _copy(finished, tmp_path, cut=layout.chunks[30].offset + 7, metadata=False)
    out = tmp_path / "elsewhere" / "rebuilt"
    report = recover_bag(bag, out=out)
    assert report.out_dir == out and report.original_path is None
    assert report.total == 30 * 48
    assert path.read_bytes() == damaged and _listing(bag) == ["fin_0.mcap"]
    assert _listing(out) == ["fin_0.mcap", "metadata.yaml"]
    assert_matches(read_bag(out).topics, expected_prefix(30 * 48))
    with pytest.raises(BagError, match="not empty"):
        recover_bag(bag, out=out)


@pytest.mark.parametrize("budget", [0, 5, 100_000])
@pytest.mark.parametrize("use_out", [False, True], ids=["in-place", "out"])
def test_full_disk_during_recovery_changes_nothing(finished: Path, layout: Layout, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch, budget: int,
                                                   use_out: bool) -> None:
    bag, path, damaged = _copy(finished, tmp_path, cut=layout.chunks[60].offset, metadata=False)
    monkeypatch.setattr(writer_module, "_open_output", lambda p: FullAfter(p, budget))
    out = tmp_path / "out"
    with pytest.raises(BagError) as exc:
        recover_bag(bag, out=out if use_out else None)
    message = str(exc.value)
    assert "\n" not in message and "No space left on device" in message and "--out DIR" in message
    assert path.read_bytes() == damaged and _listing(bag) == ["fin_0.mcap"]  # no .recovering left
    assert not out.exists()


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fso_ros.cli", "bag", *args], capture_output=True, text=True,
                          timeout=120, cwd=Path(__file__).resolve().parents[2])


def test_cli_reports_counts_and_refuses_with_one_line(finished: Path, layout: Layout,
                                                      tmp_path: Path) -> None:
    chunk = layout.chunks[20]
    bag, _, _ = _copy(finished, tmp_path / "a", {chunk.offset + 500: 0x10})
    result = _cli("recover", str(bag))
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith(f"fso bag recover: {bag}: rebuilt in place") and f"kept {N - 48} messages" in lines[0]
    assert lines[1].startswith("  dropped: /fso/error 16, /fso/control 16, /fso/power 16"), lines
    assert lines[2] == f"  skipped bytes {chunk.offset}..{layout.chunks[21].offset}: chunk CRC mismatch", lines

    raw = (finished / "fin_0.mcap").read_bytes()
    bag, path, damaged = _copy(finished, tmp_path / "b", {_topic_offset(raw, b"/fso/power") + 6: 0x01},
                               cut=layout.chunks[10].offset)
    result = _cli("recover", str(bag))
    assert result.returncode == 5 and result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
    assert "it says '/fso/pnwer'" in result.stderr and "left untouched" in result.stderr
    assert path.read_bytes() == damaged and _listing(bag) == ["fin_0.mcap", "metadata.yaml"]


@settings(max_examples=80, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_random_flips_never_lose_a_verified_chunk_or_invent_a_message(finished: Path, layout: Layout,
                                                                       data: st.DataObject) -> None:
    path = finished / "fin_0.mcap"
    size = path.stat().st_size
    summary_start = layout.summary_start
    first_chunk = layout.chunks[0].offset
    region = data.draw(st.sampled_from(["anywhere", "chunks", "records"]))
    lo, hi = {"anywhere": (0, size - 1), "chunks": (first_chunk, summary_start - 1),
              "records": (0, first_chunk - 1)}[region]
    flips = dict(data.draw(st.lists(st.tuples(st.integers(lo, hi), st.integers(1, 255)), min_size=1, max_size=4)))
    # and sometimes a cut (no summary; with or without metadata.yaml): a killed recorder's file
    cut = data.draw(st.one_of(st.none(), st.integers(first_chunk, summary_start)))
    metadata = cut is None or data.draw(st.booleans())
    if cut is not None:
        flips = {o: m for o, m in flips.items() if o < cut}
        summary_start = cut
    expected = expected_prefix(N)
    originals = {t: set(zip(expected.log_time_ns[t].tolist(), expected.publish_time_ns[t].tolist(),
                            expected.values[t].tolist())) for t in TOPICS}
    with tempfile.TemporaryDirectory() as tmp:
        bag, damaged_path, damaged = _copy(finished, Path(tmp), flips, cut=cut, metadata=metadata)
        listing = _listing(bag)
        try:
            report = recover_bag(bag)
        except BagError as exc:
            assert "\n" not in str(exc)
            # a refusal leaves everything as it was, and only damage outside the chunks can cause one
            assert damaged_path.read_bytes() == damaged and _listing(bag) == listing
            assert any(not first_chunk <= o < summary_start for o in flips), (flips, cut, str(exc))
            return
        if report.action == "none":  # the flips hit nothing that matters (e.g. a padding-free no-op)
            return
        result = read_bag(bag)
        assert set(result.topics) <= set(TOPICS)
        for topic, td in result.topics.items():
            kept = list(zip(td.log_time_ns.tolist(), td.publish_time_ns.tolist(), td.values.tolist()))
            assert len(set(kept)) == len(kept) and set(kept) <= originals[topic], topic  # nothing invented
        untouched = sum(c.messages for c in layout.chunks
                        if c.offset + c.length <= summary_start
                        and not any(c.offset <= o < c.offset + c.length for o in flips))
        summary_intact = not any(o >= summary_start for o in flips)
        if summary_intact:
            assert report.total >= untouched, (flips, cut, report)  # every chunk whose CRC verifies is kept


def test_loose_message_with_a_time_beyond_int64_is_skipped(tmp_path: Path) -> None:
    # Messages outside chunks carry no CRC: an exact Float64 record is kept, one whose log time does not
    # fit in int64 (a damaged record) is skipped and reported, not raised as anything but a report.
    from fso_ros import cdr

    head = _mcap.MAGIC + _mcap.record_bytes(Header("ros2", "another writer"))
    head += _mcap.record_bytes(Schema(id=1, data=b"float64 data", encoding="ros2msg", name="std_msgs/msg/Float64"))
    head += _mcap.record_bytes(Channel(id=1, topic="/x", message_encoding="cdr",
                                       metadata={"offered_qos_profiles": ""}, schema_id=1))
    good = _mcap.FLOAT64_RECORD.pack(0x05, _mcap.FLOAT64_BODY_LENGTH, 1, 0, 7, 6, cdr.CDR_LE_HEADER, 2.5)
    bad = _mcap.FLOAT64_RECORD.pack(0x05, _mcap.FLOAT64_BODY_LENGTH, 1, 0, -5, 6, cdr.CDR_LE_HEADER, 3.5)
    bag = tmp_path / "b"
    bag.mkdir()
    (bag / "x_0.mcap").write_bytes(head + good + bad)
    report = recover_bag(bag)
    assert report.total == 1 and [(s.offset, s.end) for s in report.skipped] == [(len(head) + 43, len(head) + 86)]
    topic = read_bag(bag).topics["/x"]
    assert topic.values.tolist() == [2.5] and topic.log_time_ns.tolist() == [7]

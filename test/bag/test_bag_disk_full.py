"""A full disk while a bag is written: one-line BagError, a failed writer, a file that recovery rebuilds.

The writer's file comes from :func:`fso_ros.bag.writer._open_output`; the tests give it a real file
(``bag_helpers.FullAfter``) that raises ``ENOSPC`` after a byte budget (with a short write first, as a
real full disk does), at every phase: the header, a chunk, the summary at close, and ``metadata.yaml``.
"""

from __future__ import annotations

import errno
from pathlib import Path

import pytest
from bag_helpers import TOPICS, FullAfter, assert_matches, expected_prefix, message

from fso_ros.bag import BagWriter, _metadata, read_bag, recover_bag
from fso_ros.bag import writer as writer_module
from fso_ros.errors import BagError


def _write_until_full(directory: Path, n: int) -> tuple[BagWriter, int, str]:
    """Write up to n messages; return the writer, how many write() calls returned, and the error."""
    writer = BagWriter(directory, chunk_size=2048)
    for topic in TOPICS:
        writer.add_topic(topic)
    for i in range(n):
        try:
            writer.write(*message(i))
        except BagError as exc:
            return writer, i, str(exc)
    try:
        writer.close()
    except BagError as exc:
        return writer, n, str(exc)
    raise AssertionError("the disk never filled")


@pytest.mark.parametrize("budget", [20_000, 20_001, 123_457])
def test_full_disk_while_writing_chunks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, budget: int) -> None:
    monkeypatch.setattr(writer_module, "_open_output", lambda p: FullAfter(p, budget))
    bag = tmp_path / "bag"
    writer, returned, error = _write_until_full(bag, 10_000)
    assert "\n" not in error and "No space left on device" in error and f"fso bag recover {bag}" in error
    in_file = writer.messages_in_file
    assert 0 < in_file < returned
    assert in_file % 48 == 0  # whole 2 KiB chunks of 48 messages, never part of one
    path = bag / "bag_0.mcap"
    # the half-written chunk was cut off: the file ends exactly after its last complete record
    assert path.stat().st_size == writer._offset < budget
    # every later call fails with the same error, and nothing more is written
    with pytest.raises(BagError) as again:
        writer.write(*message(returned))
    assert str(again.value) == error
    with pytest.raises(BagError):
        writer.close()
    assert path.stat().st_size == writer._offset
    assert not (bag / "metadata.yaml").exists()
    monkeypatch.undo()
    report = recover_bag(bag)
    assert report.total == in_file and report.skipped == ()
    assert_matches(read_bag(bag).topics, expected_prefix(in_file))


def test_full_disk_while_finalising(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Measure the data section of 3,000 messages, then give the disk exactly that much: the summary fails.
    reference = tmp_path / "reference"
    writer = BagWriter(reference, chunk_size=2048)
    for topic in TOPICS:
        writer.add_topic(topic)
    for i in range(3_000):
        writer.write(*message(i))
    writer.flush()
    data_bytes = writer._offset
    writer.close()
    monkeypatch.setattr(writer_module, "_open_output", lambda p: FullAfter(p, data_bytes + 100))
    bag = tmp_path / "bag"
    writer, returned, error = _write_until_full(bag, 3_000)
    assert returned == 3_000  # every write() succeeded; close() failed
    assert "No space left on device" in error and "\n" not in error
    assert writer.messages_in_file == 3_000
    assert not (bag / "metadata.yaml").exists()
    # the Metadata record (100 bytes do not hold it) was cut off: the file is the complete data
    assert (bag / "bag_0.mcap").stat().st_size == data_bytes
    monkeypatch.undo()
    with pytest.raises(BagError, match="fso bag recover"):
        read_bag(bag)
    report = recover_bag(bag)
    assert report.total == 3_000 and report.skipped == ()
    assert_matches(read_bag(bag).topics, expected_prefix(3_000))


def test_full_disk_while_writing_metadata_yaml(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real_open = open

    def failing_open(path, mode="r", *args, **kwargs):  # type: ignore[no-untyped-def]
        if "w" in mode:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_open(path, mode, *args, **kwargs)

    bag = tmp_path / "bag"
    writer = BagWriter(bag, chunk_size=2048)
    for topic in TOPICS:
        writer.add_topic(topic)
    for i in range(1_000):
        writer.write(*message(i))
    monkeypatch.setattr(_metadata, "open", failing_open, raising=False)
    with pytest.raises(BagError) as exc:
        writer.close()
    message_text = str(exc.value)
    assert "metadata.yaml" in message_text and "No space left on device" in message_text
    assert f"fso bag recover {bag}" in message_text and "\n" not in message_text
    assert sorted(p.name for p in bag.iterdir()) == ["bag_0.mcap"]  # no temporary file left
    monkeypatch.undo()
    report = recover_bag(bag)
    assert report.action == "metadata" and report.total == 1_000
    assert_matches(read_bag(bag).topics, expected_prefix(1_000))


def test_full_disk_at_creation(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(writer_module, "_open_output", lambda p: FullAfter(p, 10))
    with pytest.raises(BagError) as exc:
        BagWriter(tmp_path / "bag")
    assert "No space left on device" in str(exc.value)
    assert (tmp_path / "bag" / "bag_0.mcap").stat().st_size == 0  # cut back: not even part of the magic

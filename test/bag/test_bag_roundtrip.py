"""Round trip: BagWriter -> our reader, rosbags, and mcap + mcap_ros2 agree exactly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from bag_helpers import TOPICS, assert_matches, expected_prefix, message, write_bag
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from fso_ros.bag import (
    DEFAULT_QOS,
    BagWriter,
    QosProfile,
    bag_info,
    loss_window,
    messages_per_chunk,
    read_bag,
)
from fso_ros.bag._metadata import FLOAT64_TYPE_HASH
from fso_ros.errors import BagError, ParameterError

N = 12_000


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("roundtrip") / "rt"
    write_bag(directory, N, chunk_size=8192)
    return directory


def test_our_reader_reads_back_exactly(bag: Path) -> None:
    data = read_bag(bag)
    assert_matches(data.topics, expected_prefix(N))
    assert data.message_count == N
    for name, topic in data.topics.items():
        assert topic.type == "std_msgs/msg/Float64"
        assert topic.qos == (DEFAULT_QOS,)
        assert topic.log_time_ns.dtype == np.int64
        assert topic.values.dtype == np.float64
        assert not topic.values.flags.writeable


def test_metadata_counts_per_topic(bag: Path) -> None:
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    expected = expected_prefix(N).counts()
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts == expected
    assert info["message_count"] == N
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["rt_0.mcap"]
    assert info["files"][0]["message_count"] == N
    assert info["ros_distro"] == "jazzy"
    first = message(0)[2]
    last = message(N - 1)[2]
    assert info["starting_time"]["nanoseconds_since_epoch"] == first
    assert info["duration"]["nanoseconds"] == last - first
    summary = bag_info(bag)
    assert {k: v["message_count"] for k, v in summary["topics"].items()} == expected
    assert summary["message_count"] == N


def test_rosbags_reads_the_same(bag: Path) -> None:
    typestore = get_typestore(Stores.ROS2_JAZZY)
    logs: dict[str, list[int]] = {t: [] for t in TOPICS}
    vals: dict[str, list[float]] = {t: [] for t in TOPICS}
    with Reader(bag) as reader:
        assert reader.message_count == N
        assert {c.topic: c.msgcount for c in reader.connections} == expected_prefix(N).counts()
        for connection, timestamp, raw in reader.messages():
            msg = typestore.deserialize_cdr(raw, connection.msgtype)
            logs[connection.topic].append(timestamp)
            vals[connection.topic].append(msg.data)
    expected = expected_prefix(N)
    for topic in TOPICS:
        np.testing.assert_array_equal(np.array(logs[topic]), expected.log_time_ns[topic])
        np.testing.assert_array_equal(np.array(vals[topic]), expected.values[topic])


def test_mcap_library_reads_the_same(bag: Path) -> None:
    expected = expected_prefix(N)
    logs: dict[str, list[int]] = {t: [] for t in TOPICS}
    pubs: dict[str, list[int]] = {t: [] for t in TOPICS}
    vals: dict[str, list[float]] = {t: [] for t in TOPICS}
    with open(bag / "rt_0.mcap", "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()], validate_crcs=True)
        header = reader.get_header()
        assert header.profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == N
        for schema in summary.schemas.values():
            assert (schema.name, schema.encoding, schema.data) == (
                "std_msgs/msg/Float64",
                "ros2msg",
                b"float64 data",
            )
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            assert channel.metadata["offered_qos_profiles"] == DEFAULT_QOS.to_rosbag2_yaml()
            assert channel.metadata["topic_type_hash"] == FLOAT64_TYPE_HASH
        for _schema, channel, msg, decoded in reader.iter_decoded_messages(log_time_order=False):
            logs[channel.topic].append(msg.log_time)
            pubs[channel.topic].append(msg.publish_time)
            vals[channel.topic].append(decoded.data)
    for topic in TOPICS:
        np.testing.assert_array_equal(np.array(logs[topic]), expected.log_time_ns[topic])
        np.testing.assert_array_equal(np.array(pubs[topic]), expected.publish_time_ns[topic])
        np.testing.assert_array_equal(np.array(vals[topic]), expected.values[topic])


def test_mcap_stream_reader_validates_all_crcs(bag: Path) -> None:
    kinds = {type(r).__name__ for r in StreamReader(str(bag / "rt_0.mcap"), validate_crcs=True).records}
    assert {"Header", "Schema", "Channel", "Message", "MessageIndex", "DataEnd", "Footer"} <= kinds
    assert {"Statistics", "ChunkIndex", "SummaryOffset", "Metadata", "MetadataIndex"} <= kinds


def test_metadata_qos_matches_channel_qos(bag: Path) -> None:
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    with open(bag / "rt_0.mcap", "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    by_topic = {c.topic: c.metadata["offered_qos_profiles"] for c in summary.channels.values()}
    for entry in info["topics_with_message_count"]:
        meta = entry["topic_metadata"]
        # metadata.yaml v9 holds the list; the MCAP holds the same list as YAML text
        assert meta["offered_qos_profiles"] == yaml.safe_load(by_topic[meta["name"]])
        assert meta["offered_qos_profiles"][0]["reliability"] == "reliable"
        assert meta["offered_qos_profiles"][0]["durability"] == "transient_local"
        assert meta["type_description_hash"] == FLOAT64_TYPE_HASH


def test_topic_filter_and_progress(bag: Path) -> None:
    calls: list[tuple[int, int]] = []
    data = read_bag(bag, topics=["/fso/power"], progress=lambda done, total: calls.append((done, total)))
    assert list(data.topics) == ["/fso/power"]
    expected = expected_prefix(N)
    np.testing.assert_array_equal(data.topics["/fso/power"].values, expected.values["/fso/power"])
    assert calls[-1] == (N, N)
    assert len(calls) > 2
    assert all(b[0] >= a[0] for a, b in zip(calls, calls[1:]))
    with pytest.raises(BagError, match="no topic '/nope'"):
        read_bag(bag, topics="/nope")


def test_unsorted_times_are_sorted_stably(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "b") as writer:
        writer.add_topic("/x")
        for value, t in [(1.0, 30), (2.0, 10), (3.0, 20), (4.0, 10)]:
            writer.write("/x", value, t, t + 1)
    topic = read_bag(tmp_path / "b").topics["/x"]
    np.testing.assert_array_equal(topic.log_time_ns, [10, 10, 20, 30])
    np.testing.assert_array_equal(topic.values, [2.0, 4.0, 3.0, 1.0])
    np.testing.assert_array_equal(topic.publish_time_ns, [11, 11, 21, 31])


def test_write_array_equals_write_loop(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    values = rng.normal(size=5_000)
    logs = np.cumsum(rng.integers(1, 1000, size=5_000)).astype(np.int64)
    with BagWriter(tmp_path / "a", name="x", chunk_size=2048) as writer:
        writer.add_topic("/a")
        writer.write_array("/a", values, logs, logs + 3)
    with BagWriter(tmp_path / "b", name="x", chunk_size=2048) as writer:
        writer.add_topic("/a")
        for v, t in zip(values, logs):
            writer.write("/a", float(v), int(t), int(t) + 3)
    a = (tmp_path / "a" / "x_0.mcap").read_bytes()
    b = (tmp_path / "b" / "x_0.mcap").read_bytes()
    assert a == b
    topic = read_bag(tmp_path / "a").topics["/a"]
    np.testing.assert_array_equal(topic.values, values)
    np.testing.assert_array_equal(topic.publish_time_ns, logs + 3)


def test_empty_bag_and_topic_without_messages(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "e") as writer:
        writer.add_topic("/quiet", QosProfile(reliability="best_effort", durability="volatile", depth=10))
    data = read_bag(tmp_path / "e")
    assert len(data.topics["/quiet"]) == 0
    assert data.topics["/quiet"].qos[0].reliability == "best_effort"
    with Reader(tmp_path / "e") as reader:
        assert reader.message_count == 0
        assert [c.topic for c in reader.connections] == ["/quiet"]


def test_loss_window_numbers() -> None:
    assert messages_per_chunk(64 * 1024) == 1525
    assert loss_window() == 1524


def test_writer_refuses_bad_use(tmp_path: Path) -> None:
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(BagError, match="not empty"):
        BagWriter(tmp_path / "full")
    (tmp_path / "file").write_text("x")
    with pytest.raises(BagError, match="not a directory"):
        BagWriter(tmp_path / "file")
    with pytest.raises(ParameterError, match="chunk_size"):
        BagWriter(tmp_path / "c", chunk_size=10)
    assert not (tmp_path / "c").exists()
    writer = BagWriter(tmp_path / "w")
    writer.add_topic("/a")
    with pytest.raises(BagError, match="already added"):
        writer.add_topic("/a")
    with pytest.raises(ParameterError, match="topic name"):
        writer.add_topic("relative")
    with pytest.raises(BagError, match="was not added"):
        writer.write("/b", 1.0, 1, 1)
    with pytest.raises(ParameterError, match="log_time_ns"):
        writer.write("/a", 1.0, -1, 1)
    with pytest.raises(ParameterError, match="publish_time_ns"):
        writer.write("/a", 1.0, 1, 1.5)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="log_time_ns"):
        writer.write("/a", 1.0, 2**63, 1)
    with pytest.raises(ParameterError, match="value"):
        writer.write("/a", "x", 1, 1)  # type: ignore[arg-type]
    writer.write("/a", 1.0, 5, 5)
    writer.close()
    writer.close()  # harmless
    with pytest.raises(BagError, match="closed"):
        writer.write("/a", 1.0, 1, 1)
    with pytest.raises(BagError, match="closed"):
        writer.add_topic("/c")
    assert len(read_bag(tmp_path / "w").topics["/a"]) == 1


def test_exit_on_exception_still_finalises(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        with BagWriter(tmp_path / "x") as writer:
            writer.add_topic("/a")
            writer.write("/a", 2.5, 7, 7)
            raise RuntimeError("boom")
    assert (tmp_path / "x" / "metadata.yaml").is_file()
    np.testing.assert_array_equal(read_bag(tmp_path / "x").topics["/a"].values, [2.5])

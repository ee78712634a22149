"""QoS by mode: lockstep keeps the lossless profile, real time a conventional sensor-stream profile; the
recorder's bag states the QoS the publishers offered, and in real time it counts what it did not get."""

from __future__ import annotations

import json
from typing import Callable

import pytest
import yaml
from fso_testutil import NORMAL_RUN, SharedRun

from fso_ros.bag import read_bag
from fso_ros.ros.qos import fso_data_qos, fso_recorder_qos, fso_sync_qos, qos_to_dict


# The graphs launched here need the controller's certified gain, not a test of its design: the session's
# design cache (conftest.py).
pytestmark = pytest.mark.usefixtures("shared_design_cache")

def test_data_qos_by_mode() -> None:
    lock, rt = qos_to_dict(fso_data_qos("lockstep")), qos_to_dict(fso_data_qos("realtime"))
    assert (lock["reliability"], lock["durability"], lock["history"], lock["depth"]) == (
        "reliable", "transient_local", "keep_last", 1000)
    assert (rt["reliability"], rt["durability"], rt["history"], rt["depth"]) == ("best_effort", "volatile",
                                                                                  "keep_last", 5)
    # the recorder keeps everything that reaches it, and its readers match the writers of the mode
    for mode in ("lockstep", "realtime"):
        rec = qos_to_dict(fso_recorder_qos(mode))
        data = qos_to_dict(fso_data_qos(mode))
        assert rec["history"] == "keep_all"
        assert (rec["reliability"], rec["durability"]) == (data["reliability"], data["durability"])
    sync = qos_to_dict(fso_sync_qos())
    assert (sync["reliability"], sync["durability"], sync["depth"]) == ("reliable", "transient_local", 1)
    with pytest.raises(Exception, match="run.mode"):
        fso_data_qos("fast")


def test_recorder_qos_is_the_data_profile_with_keep_all_and_its_former_depth() -> None:
    """Reference: the recorder's profiles spelled out as rclpy builds them, as before the lockstep one was
    derived from fso_qos: KEEP_ALL with rclpy's default depth 10 (lockstep), the real-time depth 5."""
    from rclpy.duration import Infinite
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

    lossless = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL, liveliness=LivelinessPolicy.AUTOMATIC,
                          deadline=Infinite, lifespan=Infinite, liveliness_lease_duration=Infinite)
    assert qos_to_dict(fso_recorder_qos("lockstep")) == qos_to_dict(lossless)
    assert qos_to_dict(fso_recorder_qos("lockstep"))["depth"] == 10
    realtime = dict(qos_to_dict(fso_data_qos("realtime")), history="keep_all")
    assert qos_to_dict(fso_recorder_qos("realtime")) == realtime and realtime["depth"] == 5
    with pytest.raises(Exception, match="run.mode"):
        fso_recorder_qos("fast")


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_bag_metadata_carries_the_offered_qos_and_the_recorder_counts_losses(
        shared_launch: Callable[..., SharedRun], mode: str) -> None:
    # the normal run of the mode (shared with test_graph_integrity's no-false-alarm test)
    run = shared_launch(*NORMAL_RUN[mode])
    code, summary, stderr, bag = run.code, run.summary, run.stderr, run.bag
    assert code == 0, stderr
    expected = qos_to_dict(fso_data_qos(mode))
    metadata = yaml.safe_load((bag / "metadata.yaml").read_text())
    topics = metadata["rosbag2_bagfile_information"]["topics_with_message_count"]
    assert topics
    for entry in topics:
        offered = entry["topic_metadata"]["offered_qos_profiles"]
        offered = yaml.safe_load(offered) if isinstance(offered, str) else offered
        assert offered == [expected], entry["topic_metadata"]["name"]
    data = read_bag(bag)  # the MCAP channels agree with metadata.yaml (the reader checks)
    recorder = json.loads((run.run_dir / "mcap_recorder.json").read_text())
    # every sample the recorder received is in the bag; the ones it could not get are counted
    for key, n in recorder["received"].items():
        topic = "/fso/" + key.replace("feedback_", "feedback/")
        if n:
            assert data.topics[topic].values.size == n, topic
    assert set(recorder["lost"]) == set(recorder["received"])
    assert all(isinstance(v, int) and v >= 0 for v in recorder["lost"].values())
    assert summary["recorder_lost"] == recorder["lost"]
    if mode == "lockstep":
        assert not any(recorder["lost"].values())  # reliable: nothing can be missing

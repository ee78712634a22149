"""QoS profiles in rosbag2 Jazzy's offered_qos_profiles form."""

from __future__ import annotations

import pytest
import yaml

from fso_ros.bag import DEFAULT_QOS, QosProfile, parse_qos_profiles, qos_profiles_to_yaml
from fso_ros.errors import BagError, ParameterError

# What rosbag2 Jazzy (yaml-cpp, metadata version 9) writes for one reliable,
# transient-local publisher with Fast DDS's infinite durations.
JAZZY_TEXT = """- history: keep_last
  depth: 1000
  reliability: reliable
  durability: transient_local
  deadline:
    sec: 9223372036
    nsec: 854775807
  lifespan:
    sec: 9223372036
    nsec: 854775807
  liveliness: automatic
  liveliness_lease_duration:
    sec: 9223372036
    nsec: 854775807
  avoid_ros_namespace_conventions: false"""

# The same profile as metadata version <= 8 wrote it (integer enums).
V8_TEXT = JAZZY_TEXT
for _name in ("keep_last", "reliable", "transient_local", "automatic"):  # all = 1 in rmw
    V8_TEXT = V8_TEXT.replace(_name, "1")


def test_default_profile_text() -> None:
    assert DEFAULT_QOS.to_rosbag2_yaml() == JAZZY_TEXT
    assert qos_profiles_to_yaml([]) == ""


def test_parse_string_list_and_v8_integers() -> None:
    assert parse_qos_profiles(JAZZY_TEXT) == (DEFAULT_QOS,)
    assert parse_qos_profiles(yaml.safe_load(JAZZY_TEXT)) == (DEFAULT_QOS,)
    assert parse_qos_profiles(V8_TEXT) == (DEFAULT_QOS,)
    assert parse_qos_profiles("") == ()
    assert parse_qos_profiles([]) == ()


def test_two_publishers_round_trip() -> None:
    other = QosProfile(
        history="keep_all",
        depth=0,
        reliability="best_effort",
        durability="volatile",
        deadline=(1, 5),
        liveliness="manual_by_topic",
    )
    text = qos_profiles_to_yaml([DEFAULT_QOS, other])
    assert parse_qos_profiles(text) == (DEFAULT_QOS, other)
    assert yaml.safe_load(text) == [DEFAULT_QOS.to_rosbag2_dict(), other.to_rosbag2_dict()]


def test_unknown_policy_strings_map_to_unknown() -> None:
    item = yaml.safe_load(JAZZY_TEXT)[0]
    item["durability"] = "whatever"
    assert parse_qos_profiles([item])[0].durability == "unknown"


@pytest.mark.parametrize(
    "kwargs",
    [{"reliability": "sometimes"}, {"depth": -1}, {"deadline": (1,)}, {"history": "keep_some"}],
)
def test_invalid_profile_is_a_parameter_error(kwargs) -> None:
    with pytest.raises(ParameterError):
        QosProfile(**kwargs)


@pytest.mark.parametrize(
    "text",
    ["- history: [", "history: keep_last", "- depth: 1", "- " + JAZZY_TEXT[2:].replace("false", "maybe")],
)
def test_bad_qos_text_is_a_bag_error(text: str) -> None:
    with pytest.raises(BagError, match="offered_qos_profiles"):
        parse_qos_profiles(text)

"""The ROS side of :mod:`fso_ros.integrity`: graph queries of a node, the nodes' own check of
their inputs' writers, and the launcher's claim of an explicit domain id.

Every check here is a graph or matched-count query made at most every
:data:`WRITER_CHECK_PERIOD_S` from an executor timer (a node) or the launcher's loop, never per
sample.
"""

from __future__ import annotations

import sys
from typing import Any, Iterable, Sequence

from fso_ros.errors import GraphError
from fso_ros.integrity import UNKNOWN_NODE_NAME, Endpoint, gid_text

#: Seconds between a node's checks of the matched writers of its inputs.
WRITER_CHECK_PERIOD_S = 0.5
#: Consecutive checks that must see a second writer before a node stops: an endpoint the
#: middleware is still matching or removing is not taken for one.
WRITER_CHECK_STRIKES = 2
#: Further checks a node waits for the middleware to name the writers' nodes before it names them unnamed.
UNKNOWN_NAME_WAIT_CHECKS = 6


def publishers_by_topic(node: Any, topics: Iterable[str]) -> dict[str, list[Endpoint]]:
    """Every publisher the ROS graph lists for each of ``topics`` (absolute names), as seen by ``node``."""
    out: dict[str, list[Endpoint]] = {}
    for topic in topics:
        out[topic] = [Endpoint(topic, str(info.node_name), str(info.node_namespace), gid_text(info.endpoint_gid))
                      for info in node.get_publishers_info_by_topic(topic)]
    return out


class InputWriterWatch:
    """A node's protection when nobody watches the graph for it (nodes started one by one).

    Each input topic of an fso graph has one writer. If a subscription's matched publisher count
    stays above one for :data:`WRITER_CHECK_STRIKES` checks, :meth:`check` returns a
    :class:`GraphError` naming every publisher the graph lists for the topic (a second graph on
    the domain, a replay into a live graph, a foreign process). A publisher whose QoS does not
    match the subscription delivers nothing to it and is not counted here.

    Known limit: a writer killed with SIGKILL stays matched until the middleware's liveliness
    lease ends (Fast DDS: 20 s); a replacement started within that time counts as a second writer.
    """

    def __init__(self, node: Any, inputs: Sequence[tuple[str, Any]], expected: dict[str, str | None]) -> None:
        self.node = node
        self.inputs = list(inputs)  # (topic key, subscription with get_publisher_count and topic_name)
        self.expected = expected  # topic key -> the node expected to publish it
        self.strikes: dict[str, int] = {}

    def check(self) -> GraphError | None:
        for key, sub in self.inputs:
            try:
                count = int(sub.get_publisher_count())
            except Exception:  # destroyed meanwhile (shutdown)
                return None
            if count <= 1:
                self.strikes.pop(key, None)
                continue
            self.strikes[key] = self.strikes.get(key, 0) + 1
            if self.strikes[key] < WRITER_CHECK_STRIKES:
                continue
            topic = str(sub.topic_name)
            listed = publishers_by_topic(self.node, [topic])[topic]
            if (any(e.node_name == UNKNOWN_NODE_NAME for e in listed)
                    and self.strikes[key] < WRITER_CHECK_STRIKES + UNKNOWN_NAME_WAIT_CHECKS):
                continue  # the middleware has not named every writer's node yet: name them at a later check
            expected = self.expected.get(key)
            foreign = [e for e in listed if e.node_name != expected] or listed
            names = "; ".join(e.describe() for e in foreign[:4])
            return GraphError(f"{count} writers are matched to this node's subscription of {topic}, where the graph "
                              f"has one (" + (f"'{expected}'" if expected else "none expected") + f"): {names} "
                              "(another graph on this ROS_DOMAIN_ID, a replay into the live graph or a foreign "
                              "publisher)")
        return None


def claim_domain(domain_id: int, force: bool) -> Any:
    """The launcher's lease of an explicit ``--domain-id``: refused (GraphError, exit 6) if another fso
    graph or ROS process uses the id, unless ``force`` (then a warning, and no lease if none is free)."""
    from fso_ros.ros.domain import lease_domain_id

    try:
        return lease_domain_id(domain_id)
    except GraphError as exc:
        if not force:
            raise
        print(f"fso launch: warning: --force-domain: {str(exc).split(': two graphs')[0]}; the run's graph checks "
              "will stop it if the other graph's writers reach its topics", file=sys.stderr)
        return None


class OutputWriterWatch:
    """The replay's check of the topics it publishes: another publisher on one of them (a live graph's
    node, a second replay) for :data:`WRITER_CHECK_STRIKES` checks is a :class:`GraphError` naming it."""

    def __init__(self, node: Any, topics: Sequence[str]) -> None:
        self.node = node
        self.topics = list(topics)  # absolute names
        self.strikes: dict[str, int] = {}

    def check(self) -> GraphError | None:
        me = str(self.node.get_name())
        for topic in self.topics:
            if int(self.node.count_publishers(topic)) <= 1:
                self.strikes.pop(topic, None)
                continue
            self.strikes[topic] = self.strikes.get(topic, 0) + 1
            if self.strikes[topic] < WRITER_CHECK_STRIKES:
                continue
            listed = publishers_by_topic(self.node, [topic])[topic]
            others = [e for e in listed if e.node_name != me]
            if any(e.node_name == UNKNOWN_NODE_NAME for e in others) and (
                    self.strikes[topic] < WRITER_CHECK_STRIKES + UNKNOWN_NAME_WAIT_CHECKS):
                continue
            names = "; ".join(e.describe() for e in (others or listed)[:4])
            return GraphError(f"another writer publishes on {topic}, which this replay publishes: {names} (replay "
                              "into a graph whose sources are stopped, or use --topic-prefix)")
        return None

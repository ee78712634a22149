"""Graph integrity: who may publish on the fso topics, and whether the counts add up.

rclpy hands a subscriber no per-sample writer identity, so a foreign writer (a second graph on
the same ``ROS_DOMAIN_ID``, a replay into a live graph, any process publishing ``Float64`` on an
fso topic) is found from three independent signs:

* **the ROS graph**: every publisher of every fso topic (node name, namespace, endpoint GID)
  against the topology: each topic has its one expected publisher node (``fso/sync``: every node
  of the graph and the launcher, once each), and once the graph is complete the set of GIDs
  seen then (:class:`PublisherCheck`);
* **publication sequence numbers**: the samples of one writer carry strictly increasing
  sequence numbers, so a number that does not increase on a topic means a second writer
  (or a restarted one) (:class:`SequenceWatch`);
* **the counts**: no node may receive more samples of a topic than its publisher published
  (:func:`received_exceeding_published`).

Pure module (no rclpy): the callers query the graph and pass :class:`Endpoint` lists.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence


#: The node name rmw gives an endpoint whose node it does not know (yet).
UNKNOWN_NODE_NAME = "_NODE_NAME_UNKNOWN_"
#: Seconds an endpoint may stay without a node name before it counts as foreign (generous: on a loaded
#: machine the node names can come well after the endpoints; data injected meanwhile is found from
#: the sequence numbers).
UNKNOWN_NODE_GRACE_S = 10.0


@dataclass(frozen=True)
class Endpoint:
    """A publisher in the ROS graph."""

    topic: str
    node_name: str
    node_namespace: str
    gid: str

    @property
    def node(self) -> str:
        """The fully qualified node name (``/ns/name``)."""
        ns = self.node_namespace.rstrip("/")
        return f"{ns}/{self.node_name}"

    def describe(self) -> str:
        return f"{self.topic}: publisher of node '{self.node}' (GID {self.gid})"


def gid_text(gid: Iterable[int]) -> str:
    """An endpoint GID as rclpy prints it (hex bytes joined by dots), trailing zero bytes dropped."""
    data = [int(b) & 0xFF for b in gid]
    while data and data[-1] == 0:
        data.pop()
    return ".".join(f"{b:02x}" for b in data) or "00"


def expected_publishers(node_topics: Mapping[str, tuple[tuple[str, ...], ...]], topics: Mapping[str, str],
                        nodes: Iterable[str], sync_topic: str | None = None,
                        sync_publishers: Iterable[str] = ()) -> dict[str, frozenset[str]]:
    """Topic (absolute name) -> the node names that may publish on it, each at most once.

    ``node_topics``: the topology table (node -> (published keys, ...)); ``topics``: key -> relative
    topic name; ``nodes``: the nodes of this graph. Every fso topic is listed, also those no node of
    this graph publishes (their expected set is empty: any publisher there is foreign).
    """
    present = set(nodes)
    out: dict[str, set[str]] = {"/" + name.lstrip("/"): set() for name in topics.values()}
    for node, entry in node_topics.items():
        if node not in present:
            continue
        for key in entry[0]:
            out["/" + topics[key].lstrip("/")].add(node)
    if sync_topic is not None:
        out["/" + sync_topic.lstrip("/")] = set(sync_publishers)
    return {topic: frozenset(names) for topic, names in out.items()}


class PublisherCheck:
    """Foreign publishers of a graph whose topology is known (the launcher's graphs).

    A publisher is foreign if its node is not an expected publisher of the topic (or is in another
    namespace), if a second publisher of the same node name appears on the topic, or, once
    :meth:`freeze` has recorded the GIDs of the complete graph, if its GID is not one of them.

    The middleware lists an endpoint before it knows the endpoint's node (rmw's
    ``_NODE_NAME_UNKNOWN_``): such an endpoint is *pending* for ``unknown_grace_s``, then foreign (a
    writer of a plain DDS application never gets a node name).
    """

    def __init__(self, expected: Mapping[str, Iterable[str]], namespace: str = "/",
                 unknown_grace_s: float = UNKNOWN_NODE_GRACE_S) -> None:
        self.expected = {topic: frozenset(names) for topic, names in expected.items()}
        self.namespace = namespace.rstrip("/") or "/"
        self.baseline: dict[str, frozenset[str]] | None = None
        self.unknown_grace_s = unknown_grace_s
        self._unknown_since: dict[str, float] = {}
        #: Endpoints the last :meth:`foreign` call left pending (node not known yet).
        self.pending: list[Endpoint] = []

    def _own_name(self, endpoint: Endpoint) -> bool:
        ns = endpoint.node_namespace.rstrip("/") or "/"
        return ns == self.namespace and endpoint.node_name in self.expected.get(endpoint.topic, frozenset())

    def foreign(self, seen: Mapping[str, Sequence[Endpoint]], now: float) -> list[tuple[Endpoint, str]]:
        """(endpoint, why) of every foreign publisher in ``seen`` (topic -> its publishers) at time ``now`` (s)."""
        found: list[tuple[Endpoint, str]] = []
        self.pending = []
        unknown_now: set[str] = set()
        for topic, endpoints in seen.items():
            by_name: dict[str, list[Endpoint]] = {}
            for endpoint in endpoints:
                if endpoint.node_name == UNKNOWN_NODE_NAME:
                    unknown_now.add(endpoint.gid)
                    since = self._unknown_since.setdefault(endpoint.gid, now)
                    if now - since < self.unknown_grace_s:
                        self.pending.append(endpoint)
                    else:
                        found.append((endpoint, f"a writer whose node the middleware has not named for "
                                                f"{now - since:.1f} s (not a ROS node of this graph)"))
                    continue
                if not self._own_name(endpoint):
                    allowed = sorted(self.expected.get(topic, frozenset()))
                    found.append((endpoint, "not a node of this graph that publishes on the topic (expected: "
                                            + (", ".join(f"'{n}'" for n in allowed) or "none") + ")"))
                    continue
                by_name.setdefault(endpoint.node_name, []).append(endpoint)
            known = self.baseline.get(topic, frozenset()) if self.baseline is not None else None
            for name, same in by_name.items():
                if known is not None:
                    found += [(e, "a publisher that was not in the graph when it was complete")
                              for e in same if e.gid not in known]
                elif len(same) > 1:
                    found += [(e, f"one of {len(same)} publishers named '{name}' where this graph has one")
                              for e in same]
        self._unknown_since = {gid: t for gid, t in self._unknown_since.items() if gid in unknown_now}
        return found

    def freeze(self, seen: Mapping[str, Sequence[Endpoint]]) -> None:
        """Record the GIDs of the complete graph (call once no foreign publisher is seen)."""
        self.baseline = {topic: frozenset(e.gid for e in endpoints) for topic, endpoints in seen.items()}


def foreign_text(found: Sequence[tuple[Endpoint, str]], limit: int = 4) -> str:
    """One line naming the foreign publishers (at most ``limit``, then how many more)."""
    parts = [f"{e.describe()}: {why}" for e, why in found[:limit]]
    if len(found) > limit:
        parts.append(f"and {len(found) - limit} more")
    return "; ".join(parts)


class SequenceWatch:
    """Per topic: the publication sequence numbers of the samples taken, which strictly increase
    for one writer. A number that does not increase is a *regression*: a second writer (or a
    writer that restarted). Cheap enough for every sample (a dict lookup and a comparison)."""

    __slots__ = ("last", "regressions", "first")

    def __init__(self) -> None:
        self.last: dict[str, int] = {}
        self.regressions: dict[str, int] = {}
        #: topic key -> (sequence number, the one before it) of the first regression
        self.first: dict[str, tuple[int, int]] = {}

    def observe(self, key: str, sequence: int | None) -> None:
        if not sequence:
            return  # the middleware did not say (0 or None)
        last = self.last.get(key)
        if last is not None and sequence <= last:
            n = self.regressions.get(key, 0)
            if not n:
                self.first[key] = (sequence, last)
            self.regressions[key] = n + 1
        self.last[key] = sequence

    def report(self) -> dict[str, Any]:
        return {"sequence_regressions": dict(self.regressions),
                "first_sequence_regression": {k: list(v) for k, v in self.first.items()}}


def publisher_of(node_topics: Mapping[str, tuple[tuple[str, ...], ...]], key: str) -> str | None:
    """The node of the topology that publishes topic ``key`` (None: none does)."""
    return next((node for node, entry in node_topics.items() if key in entry[0]), None)


def received_exceeding_published(reports: Mapping[str, Mapping[str, Any] | None],
                                 node_topics: Mapping[str, tuple[tuple[str, ...], ...]],
                                 topics: Mapping[str, str]) -> list[str]:
    """Every (node, topic) whose final report received more samples than the topic's publisher's
    final report published, in words. Reports that are missing or not final are skipped (a node
    that did not finish is a failure of its own)."""
    problems = []
    for node, report in reports.items():
        if not report or not report.get("final"):
            continue
        for key, received in sorted((report.get("received") or {}).items()):
            source = publisher_of(node_topics, key)
            source_report = reports.get(source) if source is not None else None
            if not source_report or not source_report.get("final"):
                continue
            published = int((source_report.get("published") or {}).get(key, 0))
            if int(received) > published:
                problems.append(f"node '{node}' received {int(received):,} messages on /{topics[key]} but its "
                                f"publisher '{source}' published {published:,}: another writer publishes on the "
                                "topic")
    return problems


def sequence_problems(reports: Mapping[str, Mapping[str, Any] | None], topics: Mapping[str, str]) -> list[str]:
    """Every (node, topic) whose report counts sequence-number regressions, in words."""
    problems = []
    for node, report in reports.items():
        for key, n in sorted(((report or {}).get("sequence_regressions") or {}).items()):
            if n:
                first = ((report or {}).get("first_sequence_regression") or {}).get(key)
                where = f" (first: {first[0]} after {first[1]})" if first else ""
                problems.append(f"node '{node}' saw the publication sequence numbers on /{topics.get(key, key)} go "
                                f"back {n} time(s){where}: more than one writer publishes on the topic")
    return problems

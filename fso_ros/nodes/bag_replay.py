"""``bag_replay``: re-publish the Float64 topics of a recorded bag with their original timing.

Like ``ros2 bag play``: every message is published at its recorded log time
(relative to the first one) divided by ``rate``, on its recorded topic name (or
``topic_prefix`` + name, to keep a replay apart from a live graph), with the
package QoS. ``topics`` restricts the replay (default: every topic in the bag);
``loop`` starts over at the end. The documented use: replay the recorded beam and
aperture motion into a controller under test and record its response::

    fso replay runs/bag_open --topics /fso/beam_position /fso/aperture_position

with ``photodetector_feedback``, ``hinf_controller`` and ``mcap_recorder``
running (the photodetector forms the pointing error from the replayed motion,
the controller answers on ``/fso/control``).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from std_msgs.msg import Float64

from fso_ros.argcheck import check_topic_name, check_topic_prefix
from fso_ros.bag import merged_order, read_bag, replay_schedule
from fso_ros.errors import BagError, ParameterError
from fso_ros.ros.node import FsoNode
from fso_ros.ros.run import run_node
from fso_ros.nodes.node_parameters import MAX_WAIT_SUBSCRIBERS, RATE_RANGE, REPLAY_PARAMETERS

#: Seconds to wait, once every publisher has its subscribers, before the first message. A
#: publisher counts a subscription as soon as *it* has discovered the reader; the reader may
#: discover the publisher a little later and then gets the first samples only by a reliable
#: repair, about 0.1 s late (measured on a busy 2-core machine: 3 of 20 replays received their
#: first message 84-143 ms late; with this settle time, at most 5 ms late in 45).
MATCH_SETTLE_S = 0.25


class BagReplay(FsoNode):
    periodic = False  # the replay keeps the recorded timing, not the graph's sample clock
    node_parameters = REPLAY_PARAMETERS

    def __init__(self) -> None:
        super().__init__("bag_replay")
        self.bag = self.node_param("bag")
        self.rate = self.node_param("rate")
        topics = self.node_param("topics")
        self.loop = self.node_param("loop")
        prefix = self.node_param("topic_prefix")
        self.wait_subscribers = self.node_param("wait_for_subscribers")
        if not self.bag:
            raise ParameterError("parameter 'bag' is required: the bag directory to replay")
        low, high = RATE_RANGE
        if not (isinstance(self.rate, float) and np.isfinite(self.rate) and low <= self.rate <= high):
            raise ParameterError(f"parameter 'rate' = {self.rate!r} is invalid: expected a finite number in "
                                 f"[{low:g}, {high:g}]")
        if not 0 <= self.wait_subscribers <= MAX_WAIT_SUBSCRIBERS:
            raise ParameterError(f"parameter 'wait_for_subscribers' = {self.wait_subscribers} is invalid: expected "
                                 f"an integer in [0, {MAX_WAIT_SUBSCRIBERS}]")
        data = read_bag(self.bag)
        wanted = [t for t in topics if t] or list(data.topics)
        for topic in wanted:
            check_topic_name(topic, "parameter 'topics':")
        check_topic_prefix(prefix, wanted, "parameter 'topic_prefix' =")
        missing = [t for t in wanted if t not in data.topics]
        if missing:
            raise BagError(f"{self.bag}: no topic {', '.join(missing)} in the bag (it has "
                           f"{', '.join(sorted(data.topics))})")
        self.values = {t: data.topics[t].values for t in wanted}
        order = merged_order({t: data.topics[t].log_time_ns for t in wanted})
        self.order = order
        self.offsets = replay_schedule(order.log_time_ns, self.rate)
        self.pubs = [self.create_publisher(Float64, prefix + t, self.qos) for t in order.topics]
        self.position = 0
        self.cycles = 0
        self.t0: float | None = None
        self.done_at: float | None = None
        self._matched_at: float | None = None
        for t in order.topics:
            self.published[t] = 0
        self.get_logger().info(f"replaying {len(order)} messages of {len(wanted)} topics from {self.bag} at rate "
                               f"{self.rate:g}" + (" (loop)" if self.loop else ""))
        self.create_timer(0.0005, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        # a live publisher on a replayed topic would interleave its samples with the bag's: exit 6 naming it
        from fso_ros.graph_watch import WRITER_CHECK_PERIOD_S, OutputWriterWatch

        self._output_watch = OutputWriterWatch(self, [p.topic_name for p in self.pubs])
        self.create_timer(WRITER_CHECK_PERIOD_S, self._check_outputs, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _check_outputs(self) -> None:
        error = self._output_watch.check() if self.fatal is None else None
        if error is not None:
            self.fail(error)

    def _tick(self) -> None:
        if self.done:
            return
        if self.t0 is None:
            if any(p.get_subscription_count() < self.wait_subscribers for p in self.pubs):
                return
            now = time.monotonic()
            if self.wait_subscribers > 0:
                if self._matched_at is None:
                    self._matched_at = now
                if now - self._matched_at < MATCH_SETTLE_S:
                    return
            self.t0 = now
        elapsed = time.monotonic() - self.t0
        n = len(self.order)
        msg = Float64()
        while self.position < n and self.offsets[self.position] <= elapsed:
            topic_index = int(self.order.topic_index[self.position])
            msg.data = float(self.values[self.order.topics[topic_index]][self.order.message_index[self.position]])
            self.pubs[topic_index].publish(msg)
            self.published[self.order.topics[topic_index]] += 1
            self.position += 1
        if self.position >= n:
            self.cycles += 1
            if self.loop and n:
                self.position = 0
                self.t0 = time.monotonic()
            else:
                self.extra_report = {"cycles": self.cycles}
                self.finish()
                self.done_at = time.monotonic()

    def finished_and_flushed(self) -> bool:
        """Done, and given the subscribers half a second to acknowledge the last messages."""
        return self.done_at is not None and time.monotonic() - self.done_at > 0.5

    def report(self, progress: bool = False) -> dict[str, Any]:
        out = super().report(progress)
        out["bag"] = self.bag
        out["rate"] = self.rate
        return out


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_node(BagReplay, args, stop_when=lambda node: node.finished_and_flushed()))


if __name__ == "__main__":
    main()

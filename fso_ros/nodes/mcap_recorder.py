"""``mcap_recorder``: record every fso topic to a rosbag2-layout MCAP bag.

Subscribes every ``fso/*`` data topic with KEEP_ALL readers of the mode's QoS
(:func:`fso_ros.ros.qos.fso_recorder_qos`; in lockstep reliable + transient-local,
so it receives what was published before it matched, up to the transient-local
depth; in real time best-effort + volatile, so it records what reaches it and
counts the samples it did not get from the gaps in the publishers' sequence
numbers: ``lost`` in its report) and writes
``bag_dir/metadata.yaml`` + ``bag_dir/<name>_0.mcap`` (profile ``ros2``, ``cdr``,
``ros2msg`` schema). Log time = receive time, publish time = the sample's source
timestamp. Non-finite values are not written (counted and logged once per burst).

Crash safety: 64 KiB chunks go to disk as soon as they fill, and every
``flush_period_s`` the chunk being filled is written too, so a SIGKILL loses at
most the messages of the last ``flush_period_s`` (and never more than one
chunk, 1,524 messages); ``fso bag recover DIR`` rebuilds a finished bag from
what reached the disk. SIGINT/SIGTERM finalise the bag normally.

A write error (disk full, file size limit) fails the writer, which cuts the file
back to its last complete record: the recorder then stops at once with exit
status 5, and its final report says why (``bag_error``) and how many messages
the file holds; an error while finalising the bag at shutdown ends the process
with exit status 5 the same way. The launcher turns either into exit 5.
"""

from __future__ import annotations

import math
import time
from typing import Any

import rclpy
from rclpy.clock import Clock, ClockType

from std_msgs.msg import Float64

from fso_ros import cdr
from fso_ros.bag import BagWriter, QosProfile
from fso_ros.errors import BagError, ParameterError
from fso_ros.nodes.node_parameters import RECORDER_PARAMETERS
from fso_ros.ros.node import FsoNode
from fso_ros.ros.qos import fso_recorder_qos, qos_to_dict
from fso_ros.ros.run import run_node
from fso_ros.topology import TOPICS

RECORDED = tuple(TOPICS)


class McapRecorder(FsoNode):
    # Every report flushes first (write_report), so what a report counts is on disk: that is what
    # `fso bag recover` can promise after a SIGKILL. It reports after each periodic flush, so the
    # generic 1 s progress report is not needed.
    progress_period_s = None
    node_parameters = RECORDER_PARAMETERS

    def __init__(self) -> None:
        super().__init__("mcap_recorder")
        bag_dir = self.node_param("bag_dir")
        self.flush_period_s = self.node_param("flush_period_s")
        if not bag_dir:
            raise ParameterError("parameter 'bag_dir' is required: the directory of the bag to write")
        if not (math.isfinite(self.flush_period_s) and self.flush_period_s > 0):
            raise ParameterError(f"parameter 'flush_period_s' = {self.flush_period_s!r} is invalid: expected > 0")
        # The sample period and mode let an analysis put lockstep samples on simulated time (k * dt);
        # log times there are wall-clock receive times of a run faster than real time.
        self.writer = BagWriter(bag_dir, custom_data={"recorded_by": "fso_ros mcap_recorder",
                                                      "scenario_seed": str(self.scenario.seed),
                                                      "sample_period_s": repr(self.scenario.dt),
                                                      "mode": self.scenario.mode})
        self.bag_dir = bag_dir
        # The subscriptions live on a second node that no executor spins: the recorder takes their
        # samples itself, serialized (raw CDR, no message objects) and with the message info, which the
        # EventsExecutor cannot hand to a callback. That keeps the recorder far ahead of 8 topics at 1 kHz.
        self.reader = rclpy.create_node("mcap_recorder_reader", context=self.context,
                                        namespace=self.get_namespace())
        self._subs: list[tuple[str, str, Any]] = []
        # metadata.yaml and the MCAP channels carry the QoS the fso nodes offer in this mode
        offered = QosProfile.from_rosbag2_dict(qos_to_dict(self.qos))
        #: Real time (best effort): samples that never reached the recorder, from the gaps in the
        #: publication sequence numbers (one publisher per topic in an fso graph).
        self.lost: dict[str, int] = {}
        self._last_sequence: dict[str, int] = {}
        for key in RECORDED:
            self.track_input(key, math.nan)
            self.lost[key] = 0
            sub = self.reader.create_subscription(Float64, TOPICS[key], _never_called,
                                                  fso_recorder_qos(self.scenario.mode), raw=True)
            self.writer.add_topic(sub.topic_name, offered)
            self._subs.append((key, sub.topic_name, sub))
        self._next_flush = time.monotonic() + self.flush_period_s
        # KEEP_ALL readers queue everything in between, so the period only sets the latency to disk.
        self.create_timer(0.01, self._drain, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"recording {len(RECORDED)} topics to {bag_dir}")

    def begin(self, epoch: float | None = None) -> None:
        del epoch
        # The recorder has no sample period: it records whatever arrives, in every mode.
        self.mark_started()

    def writer_watch_inputs(self) -> list[tuple[str, Any]]:
        return [(key, sub) for key, _, sub in self._subs]

    def _drain(self) -> None:
        if self.writer.error is not None:
            return  # failed: the node is stopping (the error ended the spin)
        write = self.writer.write
        observe = self.sequences.observe
        for key, topic, sub in self._subs:
            handle = sub.handle
            with handle:
                while True:
                    taken = handle.take_message(Float64, True)
                    if taken is None:
                        break
                    raw, info = taken
                    self.received[key] += 1
                    sequence = info.get("publication_sequence_number")
                    if sequence:
                        last = self._last_sequence.get(key)
                        if last is not None and sequence > last + 1:
                            self.lost[key] += sequence - last - 1
                        self._last_sequence[key] = sequence
                        observe(key, sequence)  # a number going back: a second writer on the topic
                    value = cdr.DATA.unpack_from(raw, cdr.DATA_OFFSET)[0]
                    if not math.isfinite(value):
                        self.sanitize(key, value)  # counted and logged once per burst; nothing is written
                        continue
                    # A write error (disk full) propagates out of the executor: run_node reports it
                    # (exit 5) after the final report, which carries writer.error.
                    write(topic, value, info["received_timestamp"], info["source_timestamp"])
        now = time.monotonic()
        if now >= self._next_flush:
            self._next_flush = now + self.flush_period_s
            self.write_report()  # flushes first

    @property
    def report_period_s(self) -> float | None:
        return self.flush_period_s

    def write_report(self, progress: bool = False) -> None:
        try:
            self.writer.flush()  # the open chunk first: a report never counts what is not in the file
        finally:
            super().write_report(progress)  # also after a failed flush: the report then says why

    def report(self, progress: bool = False) -> dict[str, Any]:
        out = super().report(progress)
        out["bag"] = self.bag_dir
        out["messages_written"] = self.writer.message_count
        out["messages_in_file"] = self.writer.messages_in_file
        out["bag_error"] = self.writer.error
        out["bag_finalised"] = self.writer.closed and self.writer.error is None
        out["lost"] = dict(self.lost)
        return out

    def destroy_node(self) -> None:
        failed_before = self.writer.error is not None
        try:
            if not failed_before:
                self._drain()  # what arrived since the last timer tick
                self.writer.close()
        except BagError:
            pass  # kept in writer.error, reported below
        finally:
            try:
                self.write_report()  # the counts of the finalised bag (the shutdown report came before the drain)
            except BagError:
                pass
            if self.writer.error is None:
                self.get_logger().info(f"bag finalised: {self.bag_dir} ({self.writer.message_count} messages)")
            else:
                self.get_logger().error(f"bag not finalised: {self.writer.error}")
            self.reader.destroy_node()
            super().destroy_node()
        if self.writer.error is not None and not failed_before:
            raise BagError(self.writer.error)  # the process's exit status (run_node): 5


def _never_called(msg: Any) -> None:
    raise AssertionError("the recorder's reader node is never spun")


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_node(McapRecorder, args))


if __name__ == "__main__":
    main()

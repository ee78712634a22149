"""``main()`` of every node process: check the command line, build the node, spin and run its loops,
write the final report, clean up; one exit code."""

from __future__ import annotations

import gc
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException

from fso_ros.errors import FsoError, ParameterError
from fso_ros.ros.args import check_ros_arguments, set_node_args, wants_help
from fso_ros.ros.help import node_help
from fso_ros.ros.loops import LOOPS
from fso_ros.ros.node import FsoNode
from fso_ros.ros.signals import install_stop_handlers, stop_signal
from fso_ros.ros.spin import RCLError, make_executor, spin_until_shutdown


def _one_line(text: str) -> str:
    """rcl's error text, on one line and without its source locations (', at /project/src/...')."""
    return " ".join(text.split(", at /")[0].split())


def run_node(factory: Callable[[], FsoNode], args: list[str] | None = None, executor_kind: str | None = None,
             stop_when: Callable[[Any], bool] | None = None) -> int:
    """``main()`` of every node: init, build (clear one-line errors), spin until shutdown, report, clean up.

    ``--help`` (before any ``--ros-args``) prints the node's parameters and topics and returns 0
    without initialising ROS. In real time the spin is interrupted when the run starts,
    :data:`~fso_ros.ros.loops.REALTIME` serves the slots, and spinning goes on once the run is done (until the
    node is stopped). An error a callback records (:attr:`FsoNode.fatal`, e.g. a peer in another
    mode) stops the node with that error's exit code.
    """
    argv = list(sys.argv if args is None else args)
    program = Path(argv[0]).name if argv else "fso_ros"
    if wants_help(argv):
        print(node_help(factory))
        return 0
    set_node_args(argv)
    try:
        check_ros_arguments(argv)
        rclpy.init(args=args)
    except FsoError as exc:
        return _report_error(exc, program)
    except (RCLError, RuntimeError) as exc:  # rcl parses the --ros-args (and every --params-file) itself
        return _report_error(ParameterError(f"invalid ROS arguments: {_one_line(str(exc))}"), program)
    install_stop_handlers()  # a signal during start-up is a clean stop too, not a traceback
    node: FsoNode | None = None
    executor: Any = None
    code = 0
    try:
        node = factory()
        built = node
        # Start-up garbage (parameters, synthesis, imports) is frozen out of the collector, before the
        # run starts: a full collection over it during a real-time run would cost missed slots.
        gc.collect()
        gc.freeze()
        executor = make_executor(executor_kind or node.scenario.executor, context=node.context)

        def should_stop() -> bool:
            return (any(loop.pending(built) for loop in LOOPS) or built.fatal is not None
                    or (stop_when is not None and stop_when(built)))

        # Waiting for the epoch in real time, the loop must notice it within a few ms (the shared epoch
        # is 0.25 s after it is announced); otherwise 50 ms bounds the reaction.
        waiting_period = 0.002 if node.scenario.mode == "realtime" else 0.05
        while True:
            spin_until_shutdown(node, executor=executor, should_stop=should_stop,
                                period_s=waiting_period if not node.started else 0.05)
            stopped = node.fatal is not None or stop_signal() is not None or not node.context.ok() or (
                stop_when is not None and stop_when(node))
            loop = None if stopped else next((candidate for candidate in LOOPS if candidate.pending(node)), None)
            if loop is not None:
                loop.run(node, executor)
                if loop.ends_hand_started_run and node.done and not node.launched:
                    break  # e.g. a real-time node started by hand with -p run.steps:=N, its N slots served
            if node.fatal is not None:
                # said in the report first: waiting for the peers' acknowledgements takes up to 2 s, and
                # the launcher's watchdog must not take this node for a stalled one meanwhile
                node.stopping_on_error = str(node.fatal)
                node.write_report()
                node.let_peers_hear()
                raise node.fatal
            if loop is None:
                break
    except FsoError as exc:
        code = _report_error(exc, program)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            if executor is not None:
                executor.shutdown(timeout_sec=1.0)
        finally:
            if node is not None:
                node.final = True
                try:
                    node.write_report()
                    node.get_logger().info(f"shutting down: {node.summary_line()}")
                except FsoError as exc:  # e.g. the recorder's last flush on a full disk
                    code = code or _report_error(exc)
                finally:
                    try:
                        node.destroy_node()
                    except FsoError as exc:  # an error at shutdown (a bag not finalised) is the result
                        code = code or _report_error(exc)
            rclpy.try_shutdown()
    return code


def _report_error(exc: FsoError, program: str | None = None) -> int:
    """Print ``exc`` as the node's one-line error (``program`` default: this process's name); its exit code."""
    print(f"{sys.argv[0].rsplit('/', 1)[-1] if program is None else program}: error: {exc}", file=sys.stderr)
    return exc.exit_code

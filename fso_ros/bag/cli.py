"""``fso bag info|recover`` and ``fso replay``: command-line access to bags."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any


def cmd_info(args: argparse.Namespace) -> int:
    from fso_ros.bag import bag_info
    from fso_ros.cliutil import print_json

    info = bag_info(args.bag)
    if args.json:
        print_json(info)
    else:
        for key, value in info.items():
            print(f"{key}: {value}")
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    from fso_ros.bag import recover_bag
    from fso_ros.cliutil import print_json

    report = recover_bag(args.bag, out=args.out)
    where = (f"rebuilt into {report.out_dir}" if report.out_dir is not None
             else f"rebuilt in place, the original kept as {report.original_path}"
             if report.action == "rebuilt" else report.action)
    out = {"bag": args.bag, "action": report.action, "out": None if report.out_dir is None else str(report.out_dir),
           "original": None if report.original_path is None else str(report.original_path),
           "messages_recovered": report.messages_recovered, "total": report.total,
           "messages_dropped": report.messages_dropped,
           "skipped": [{"offset": s.offset, "end": s.end, "reason": s.reason} for s in report.skipped],
           "repairs": list(report.notes), "note": report.lost_window_note}
    if args.json:
        print_json(out)
    else:
        print(f"fso bag recover: {args.bag}: {where}; kept {report.total} messages "
              f"({', '.join(f'{t} {n}' for t, n in report.messages_recovered.items())})")
        if report.messages_dropped is None:
            print("  dropped: unknown per topic (the file has no summary or metadata.yaml that counts them)")
        elif any(report.messages_dropped.values()):
            print("  dropped: " + ", ".join(f"{t} {n}" for t, n in report.messages_dropped.items() if n))
        for skipped in report.skipped:
            print(f"  skipped bytes {skipped.offset}..{skipped.end}: {skipped.reason}")
        for repair in report.notes:
            print(f"  repaired: {repair}")
        print(f"  {report.lost_window_note}")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from fso_ros import argcheck
    from fso_ros.nodes.node_parameters import MAX_WAIT_SUBSCRIBERS, RATE_RANGE
    from fso_ros.paramfile import ros_string

    # Every argument is checked before ROS starts: one line and exit 2, not a node's traceback or a
    # replay that never ends (--rate 1e-300 spreads the bag over 1e297 seconds).
    argcheck.check_number(args.rate, "--rate", *RATE_RANGE)
    argcheck.check_integer(args.wait_for_subscribers, "--wait-for-subscribers", 0, MAX_WAIT_SUBSCRIBERS)
    for topic in args.topics or []:
        argcheck.check_topic_name(topic, "--topics")
    # Validate the bag before starting ROS, so a bad path is one line and exit 5.
    from fso_ros.bag import bag_info

    info = bag_info(args.bag)
    known = list(args.topics or []) or [str(t) for t in (info.get("topics") or {})]
    argcheck.check_topic_prefix(args.topic_prefix, known, "--topic-prefix")
    # Discovery never leaves this machine, whatever the caller's environment says.
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    # strings are passed quoted: rcl types an unquoted '-p' value (a bag named 1e3 would be a double)
    ros_args = ["--ros-args", "-p", f"bag:={ros_string(str(args.bag))}", "-p", f"rate:={float(args.rate)!r}",
                "-p", f"loop:={'true' if args.loop else 'false'}",
                "-p", f"wait_for_subscribers:={args.wait_for_subscribers}"]
    if args.topics:
        ros_args += ["-p", "topics:=[" + ",".join(ros_string(t) for t in args.topics) + "]"]
    if args.topic_prefix:
        ros_args += ["-p", f"topic_prefix:={ros_string(args.topic_prefix)}"]
    from fso_ros.nodes import bag_replay  # rclpy: imported only once every argument is checked

    try:
        bag_replay.main([sys.argv[0], *ros_args])
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def register(sub: Any) -> None:
    p = sub.add_parser("bag", help="inspect or recover a bag")
    bag_sub = p.add_subparsers(dest="bag_command", required=True)
    q = bag_sub.add_parser("info", help="topics, counts and duration of a bag")
    q.add_argument("bag")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_info)
    q = bag_sub.add_parser("recover", help="rebuild a finished, indexed bag after a crash of the recorder, a full "
                           "disk or damage (keeps every chunk whose CRC verifies)")
    q.add_argument("bag")
    q.add_argument("--out", metavar="DIR", help="write the rebuilt bag to this new directory and leave BAG untouched "
                   "(e.g. when BAG's disk is full)")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_recover)

    p = sub.add_parser("replay", help="re-publish a bag's topics with their recorded timing")
    p.add_argument("bag")
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--topics", nargs="+")
    p.add_argument("--loop", action="store_true")
    p.add_argument("--topic-prefix", default="")
    p.add_argument("--wait-for-subscribers", type=int, default=1,
                   help="start when every topic has this many subscribers (0: at once)")
    p.set_defaults(func=cmd_replay)

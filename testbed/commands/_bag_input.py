"""The bag input that ``testbed replay`` and ``testbed fit`` share: arguments and reading."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from mocap.bags import CorruptBagError, Recorded, load_topic_map, open_bag, read_recorded
from testbed.runs import RunFolder


def add_bag_input(parser: argparse.ArgumentParser) -> None:
    """The positional ``bag``, ``--topics MAP.toml`` and ``--scenario``."""
    parser.add_argument("bag", type=Path, help="a ROS 1 .bag file or a ROS 2 bag folder")
    parser.add_argument(
        "--topics",
        type=Path,
        default=None,
        help="topic map (TOML) for other labs' names (default: vrpn_client_ros, ardrone_autonomy)",
    )
    parser.add_argument(
        "--scenario",
        default=None,
        help="scenario name or file (default: the bag's own, else lab_2drone)",
    )


def read_bag(
    run: RunFolder,
    args: argparse.Namespace,
    *,
    listing: bool = False,
    skip: tuple[str, ...] = (),
) -> Recorded:
    """Read ``args.bag`` with the ``args.topics`` map into a :class:`Recorded`.

    The run's summary gets ``bag``, ``format``, ``topics`` (type, count, decodable) and
    ``messages``, saved before the messages are read, and ``read_before_damage`` when the
    bag is damaged part way (the error then propagates). ``listing`` prints the bag's
    format and topics first (so they show even when reading then fails). ``skip``: topic
    kinds (``TopicMap`` fields, e.g. ``estimate``) the command does not use, left unread
    unless the map file names them.
    """
    s = run.summary
    s["bag"] = str(args.bag)
    tmap = load_topic_map(args.topics)
    unused: dict[str, Any] = {k: "" for k in skip if k not in tmap.given}  # "" matches none
    tmap = dataclasses.replace(tmap, **unused) if unused else tmap
    try:
        with open_bag(args.bag) as bag:
            s["format"] = bag.format
            s["topics"] = {
                t.topic: {"type": t.msgtype, "count": t.count, "decodable": t.decodable}
                for t in bag.topics.values()
            }
            s["messages"] = bag.message_count
            if listing:
                print(f"{args.bag}: {bag.format}, {bag.message_count} messages")
                for t in bag.topics.values():
                    print(f"  {t.topic:<44} {t.msgtype:<36} {t.count:>8}")
            run.save_summary()
            rec = read_recorded(bag, tmap)
    except CorruptBagError as exc:
        s["read_before_damage"] = exc.read
        raise
    return rec

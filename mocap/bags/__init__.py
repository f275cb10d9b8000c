"""ROS bag I/O of the lab's streams (rosbags): write a trial's bag, read a lab's or a trial's.

The public face, one import for a user of the bags::

    from mocap.bags import open_bag, read_recorded, load_topic_map, BagWriter, ProcessBagWriter

- :mod:`mocap.bags.bagfile`: the streaming writer (ROS 2 MCAP, ROS 2 sqlite3, ROS 1) and
  the reader, with the bag errors a user can meet (:class:`BagError` and its kinds);
- :mod:`mocap.bags.writer_process`, :mod:`mocap.bags.writer_child`: the same writer in a
  separate process, as a lab records with ``rosbag record``;
- :mod:`mocap.bags.rosmsg`: mocap frames <-> ``geometry_msgs/PoseStamped``;
- :mod:`mocap.bags.messages`, :mod:`mocap.bags.wire`, :mod:`mocap.bags.wire_kernels`: the
  other messages a trial records, and their fast encoders;
- :mod:`mocap.bags.recorded`: what a bag recorded, per body, under a topic map;
- :mod:`mocap.bags.salvage`: what a truncated bag still holds.
"""

from mocap.bags.bagfile import (
    BAG_FORMATS,
    BagError,
    BagFormat,
    BagReader,
    BagWriter,
    CorruptBagError,
    DiskFullError,
    bag_path,
    check_format,
    open_bag,
)
from mocap.bags.recorded import BodyRecord, Recorded, TopicMap, load_topic_map, read_recorded
from mocap.bags.writer_process import ProcessBagWriter

__all__ = [
    "BAG_FORMATS",
    "BagError",
    "BagFormat",
    "BagReader",
    "BagWriter",
    "BodyRecord",
    "CorruptBagError",
    "DiskFullError",
    "ProcessBagWriter",
    "Recorded",
    "TopicMap",
    "bag_path",
    "check_format",
    "load_topic_map",
    "open_bag",
    "read_recorded",
]

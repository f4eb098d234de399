"""Type stores for the bags: ROS 2 Humble (rosbag2) or ROS 1 Noetic (rosbag1) standard
messages, plus the message definitions shipped in `msg/` (priboot's own, ackermann_msgs, and
tf2_msgs for ROS 1), each registered only where the store lacks it."""

from __future__ import annotations

from functools import cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

MSG_DIR = Path(__file__).with_name("msg")
EXTRA_TYPES = {
    "ackermann_msgs/msg/AckermannDrive": "AckermannDrive.msg",
    "ackermann_msgs/msg/AckermannDriveStamped": "AckermannDriveStamped.msg",
    "priboot_msgs/msg/TrafficSignal": "TrafficSignal.msg",
    "priboot_msgs/msg/TrafficSignalArray": "TrafficSignalArray.msg",
    "tf2_msgs/msg/TFMessage": "TFMessage.msg",
}


@cache
def typestore(ros1: bool) -> Typestore:
    """The store for ROS 1 (Noetic) or ROS 2 (Humble), with priboot's extra types added."""
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    missing = {name: file for name, file in EXTRA_TYPES.items() if name not in store.types}
    for name, file in missing.items():
        store.register(get_types_from_msg((MSG_DIR / file).read_text(), name))
    return store

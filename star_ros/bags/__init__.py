"""rosbag2 bags in pure Python (no rclpy): writing durably, reading once, repairing.

``writer`` (:class:`BagWriter`), ``reader`` (:class:`BagReader`, :func:`read_messages`),
``storage`` (the sqlite3 and MCAP files of a bag), ``mcap`` (MCAP records, complete or not),
``types`` (the process-wide typestore), ``repair`` (``ros2 run star_ros bag_repair``).
"""
from .errors import BagError
from .reader import (BagMessage, BagReader, TopicInfo, bag_topics, describe_topics, open_bag,
                     read_messages, read_raw)
from .storage import STORAGE_FORMATS
from .types import ensure_types, installed_msg_files, qos_from_rclpy, register_msg_files, typestore
from .writer import DEFAULT_FLUSH_PERIOD, BagWriter

__all__ = [
    'BagError', 'BagMessage', 'BagReader', 'BagWriter', 'DEFAULT_FLUSH_PERIOD', 'STORAGE_FORMATS',
    'TopicInfo', 'bag_topics', 'describe_topics', 'ensure_types', 'installed_msg_files',
    'open_bag', 'qos_from_rclpy', 'read_messages', 'read_raw', 'register_msg_files', 'typestore',
]

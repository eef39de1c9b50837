"""ROS-free rosbag2 (Jazzy) compatible MCAP recording: schemas, bag writer, reading and repair."""
from rvd.recording.bag_writer import BagWriter, dump_qos_profiles, normalize_qos, qos_profile
from rvd.recording.repair import (
    BagMessage,
    RepairResult,
    read_bag_messages,
    read_bag_metadata,
    recover_records,
    repair_bag,
)
from rvd.recording.schemas import MessageSchema, full_message_text, message_schema, type_hash

__all__ = [
    "BagMessage", "BagWriter", "MessageSchema", "RepairResult", "dump_qos_profiles",
    "full_message_text", "message_schema", "normalize_qos", "qos_profile", "read_bag_messages",
    "read_bag_metadata", "recover_records", "repair_bag", "type_hash",
]

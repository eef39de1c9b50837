"""ROS-free rosbag2 (Jazzy) compatible MCAP recording: schemas, writer, reading, checking, repair."""
from rvd.recording.bag_writer import BagWriter, dump_qos_profiles, normalize_qos, qos_profile
from rvd.recording.check import CheckReport, check_bag
from rvd.recording.losses import Losses
from rvd.recording.reading import (
                                   BagMessage,
                                   BagReader,
                                   bag_topics,
                                   is_finalized,
                                   mcap_files,
                                   read_bag_messages,
                                   read_bag_metadata,
)
from rvd.recording.repair import RepairError, RepairResult, recover_records, repair_bag
from rvd.recording.schemas import MessageSchema, full_message_text, message_schema, type_hash

__all__ = [
    "BagMessage", "BagReader", "BagWriter", "CheckReport", "Losses", "MessageSchema", "RepairError",
    "RepairResult", "bag_topics", "check_bag", "dump_qos_profiles", "full_message_text",
    "is_finalized", "mcap_files", "message_schema", "normalize_qos", "qos_profile",
    "read_bag_messages", "read_bag_metadata", "recover_records", "repair_bag", "type_hash",
]

"""rosbag2 (version 9, MCAP) bags for nanopos: writing with rosbags (offered QoS, RIHS01 type hashes,
periodic chunk flushes so a killed recorder leaves a readable prefix), reading without ROS (info,
raw messages, frames as numpy arrays), and recovery of bags whose writer died (`reindex`).
"""
from nanopos_tools.bags.reader import (
    BagError,
    BagInfo,
    Progress,
    RawMessage,
    TopicData,
    TopicInfo,
    bag_files,
    bag_info,
    iter_raw,
    qos_from_dict,
    read_messages,
    read_topics,
    reindex,
)
from nanopos_tools.bags.writer import DEFAULT_QOS, BagWriter

__all__ = ["DEFAULT_QOS", "BagError", "BagInfo", "BagWriter", "Progress", "RawMessage", "TopicData", "TopicInfo",
           "bag_files", "bag_info", "iter_raw", "qos_from_dict", "read_messages", "read_topics", "reindex"]

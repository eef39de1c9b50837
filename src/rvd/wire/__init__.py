"""The wire interface without ROS: topic names, frames and QoS; state <-> message fields; CDR codecs."""

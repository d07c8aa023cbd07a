"""The ROS layer every node shares: QoS per stream (qos), node start-up and parameter helpers (node_util), and message
conversions of the common topics (conversions). Nodes of every package import these."""

"""ROS-free parts shared by the nodes: the device's safety layer (command validation, watchdog, force limit)."""

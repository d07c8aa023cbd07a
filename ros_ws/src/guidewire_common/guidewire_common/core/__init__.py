"""ROS-free parts shared by the nodes: the device's safety layer (command validation, watchdog, force limit), the
catch-up clock of a fixed-step loop, and the watch on inputs that stop coming."""

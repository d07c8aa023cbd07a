"""Thin rclpy parts of guidewire_bringup: the bag recorder and player, topic tools, the Foxglove bridge and the
run script's graph monitor."""

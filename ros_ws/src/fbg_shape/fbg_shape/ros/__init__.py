"""Thin rclpy nodes and message conversions of fbg_shape."""

"""Thin rclpy nodes and message conversions of nav_policy."""

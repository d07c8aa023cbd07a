"""Thin rclpy nodes and message conversions of fluoro_motion."""

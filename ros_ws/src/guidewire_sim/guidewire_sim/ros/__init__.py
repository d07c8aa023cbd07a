"""Thin rclpy nodes and message conversions of guidewire_sim."""

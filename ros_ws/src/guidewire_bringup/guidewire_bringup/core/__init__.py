"""ROS-free core of guidewire_bringup (numpy/torch only; never imports rclpy or message types)."""

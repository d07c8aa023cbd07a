"""ROS-free core of guidewire_sim (numpy/torch only; never imports rclpy or message types)."""

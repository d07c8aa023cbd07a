"""ROS-free core of fbg_shape (numpy/torch only; never imports rclpy or message types)."""

"""ROS-free core of fluoro_motion (numpy/torch only; never imports rclpy or message types)."""

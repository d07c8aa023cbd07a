"""ROS-free core of nav_policy (numpy/torch only; never imports rclpy or message types)."""

"""ROS 2 node wrappers (the only modules here that import rclpy)."""

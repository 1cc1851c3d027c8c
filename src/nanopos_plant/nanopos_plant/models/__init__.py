"""Stage, instrumentation and trajectory kernels (plain Python, no rclpy)."""

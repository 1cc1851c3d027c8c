"""Control-law kernels, one module per method of the thesis (plain Python, no rclpy)."""

"""Adaptive-law kernels of chapters 5-6 and appendix D (plain Python, no rclpy)."""

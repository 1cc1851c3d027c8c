"""A subscriber in the test process (own rclpy context on the test's private domain) that keeps
every message of one topic; spun by a background thread with spin_once, stopped before shutdown."""
from __future__ import annotations

import threading
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile


class Listener:
    def __init__(self, domain_id: int, topic: str, msg_type: Any, qos: QoSProfile) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("test_listener", context=self.context)
        self.messages: list[Any] = []
        self._lock = threading.Lock()
        self.node.create_subscription(msg_type, topic, self._on_message, qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _on_message(self, msg: Any) -> None:
        with self._lock:
            self.messages.append(msg)

    def _spin(self) -> None:
        while not self._stop:
            self.executor.spin_once(timeout_sec=0.05)

    def latest(self) -> Any:
        with self._lock:
            return self.messages[-1] if self.messages else None

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=5)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)

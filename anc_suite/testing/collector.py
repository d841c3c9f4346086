"""A sample collector for tests: frames of some topics by index, in a private node."""
from __future__ import annotations

import os
import threading
import time

__all__ = ['SampleCollector']


class SampleCollector:
    """Collects sample frames of some topics by index (duplicates dropped) in a private node on
    its own EventsExecutor — for checking what other processes publish.

    Parameters
    ----------
    context : rclpy.Context
        An initialised context (e.g. the ``ros_context`` fixture).
    topics : iterable of str
        Relative topic names (``plant/y``, ``plant/u``, …).
    namespace : str
        Namespace of the collector node.
    """

    def __init__(self, context, topics, namespace: str = ''):
        from rclpy.experimental import EventsExecutor
        from rclpy.node import Node
        from std_msgs.msg import Float64MultiArray

        from anc_msgs_py import sample_qos
        from anc_msgs_py.cdr import decode_frame

        self.node = Node(f'collector_{os.getpid()}', context=context, namespace=namespace)
        self.data: dict[str, dict[int, float]] = {t: {} for t in topics}
        self.duplicates = {t: 0 for t in topics}
        self.executor = EventsExecutor(context=context)
        self.executor.add_node(self.node)

        def make(topic):
            store = self.data[topic]

            def cb(raw):
                k0, values = decode_frame(raw)
                # (runs under self._lock when spun by the background thread)
                for i, v in enumerate(values.tolist()):
                    if k0 + i in store:
                        self.duplicates[topic] += 1
                    else:
                        store[k0 + i] = v
            return cb

        self._subs = [self.node.create_subscription(Float64MultiArray, t, make(t), sample_qos(),
                                                    raw=True) for t in topics]
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = False

    def start(self) -> SampleCollector:
        """Spin in a background thread (so nothing is lost while the test blocks, e.g. on a
        subprocess); :meth:`close` stops it."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name='collector', daemon=True)
            self._thread.start()
        return self

    def _loop(self) -> None:
        while not self._stop:
            try:
                with self._lock:
                    self.executor.spin_once(timeout_sec=0.01)
            except Exception:          # context shut down under us
                return

    def _spin_once(self, timeout: float) -> None:
        if self._thread is not None:
            time.sleep(timeout)
        else:
            self.executor.spin_once(timeout_sec=timeout)

    def spin(self, seconds: float = 0.05) -> None:
        end = time.monotonic() + seconds
        while True:
            self._spin_once(max(0.0, min(0.02, end - time.monotonic())))
            if time.monotonic() >= end:
                return

    def spin_until(self, predicate, timeout: float) -> bool:
        """Spin (or, with :meth:`start`, wait) until ``predicate()`` or ``timeout`` s."""
        end = time.monotonic() + timeout
        while True:
            with self._lock:
                if predicate():
                    return True
            if time.monotonic() >= end:
                return False
            self._spin_once(0.02)

    def count(self, topic: str) -> int:
        with self._lock:
            return len(self.data[topic])

    def last_index(self, topic: str) -> int:
        with self._lock:
            d = self.data[topic]
            return max(d) if d else -1


    def array(self, topic: str, n: int | None = None):
        """Values of indices 0 … n−1 (NaN where missing)."""
        import numpy as np

        with self._lock:
            items = list(self.data[topic].items())
        n = (max(k for k, _ in items) + 1 if items else 0) if n is None else n
        out = np.full(n, np.nan)
        for k, v in items:
            if k < n:
                out[k] = v
        return out

    def close(self) -> None:
        self._stop = True
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()

    def matched(self, topics=None) -> bool:
        """True when the subscriptions of ``topics`` (default: all) have a matched publisher."""
        with self._lock:
            return all(s.get_publisher_count() > 0 for t, s in zip(self.data, self._subs, strict=True)
                       if topics is None or t in topics)

"""A watcher for the two-host tests: run on one host, it prints ``k=<last index> zeros=<run of
u = 0 at the end> n=<samples seen>`` of ``plant/u`` every 0.05 s until stdin closes."""
import sys
import threading
import time

import numpy as np
import rclpy

from anc_suite.testing import SampleCollector


def main() -> int:
    rclpy.init()
    col = SampleCollector(rclpy.get_default_context(), ['plant/u']).start()
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    try:
        while not done.is_set():
            u = col.array('plant/u')
            seen = np.isfinite(u)
            nz = np.nonzero(seen & (u != 0.0))[0]
            last_driven = int(nz[-1]) if nz.size else -1
            print(f'k={col.last_index("plant/u")} driven={last_driven} n={int(seen.sum())}',
                  flush=True)
            time.sleep(0.05)
    finally:
        col.close()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())

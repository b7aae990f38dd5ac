"""How long this thread waits while another one computes: what a bind or a solve beside Blender's
main thread costs that thread (the interpreter lock held)."""

import threading
import time


def longest_wait_beside(call):
    """Run ``call`` on another thread; return the longest this thread waited meanwhile (seconds)."""
    beside = threading.Thread(target=call)
    gaps, last = [], time.perf_counter()
    beside.start()
    while beside.is_alive():
        sum(range(200))
        now = time.perf_counter()
        gaps.append(now - last)
        last = now
    beside.join()
    return max(gaps)

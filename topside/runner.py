"""The topside's real-time driver: tick on each ImuBatch arrival, or at the control period without one.

Ticking on arrival keeps the latency from IMU read to goal write down to the compute time (the node
decimates control to its own rate); the timeout keeps the watchdogs (stale data, lost liveliness)
running when nothing arrives.

Measures each tick and counts the control deadlines missed. Each ImuBatch has one deadline: its goals
written within one control period of the batch's read time on the subsea side. A batch misses it when
the goals come later (``late_writes``) or never (``batches_skipped``: a gap in the subsea node's
sequence numbers, lost on the way or superseded by a newer batch before a tick took it). Apart from
that, ``input_gaps`` counts ticks later than one period plus ``slack_s`` after the previous one: jitter
in the batches' arrival (the subsea node's schedule, the network), which delays no goal write past its
deadline unless it also shows in the counts above.
"""

from __future__ import annotations

import gc
import logging
import threading
import time

import numpy as np

log = logging.getLogger(__name__)


def freeze_heap() -> None:
    """Move everything allocated so far (the modules, numba's compiled kernels, the node) out of the garbage
    collector's reach: its collections then scan only what the cycles allocate. Without it, a full collection
    over the start-up heap lands in a cycle now and then (the bench's 3-segment cycle p99 540-780 us for a p50
    of 415, 503-519 with it). Call it once the node is built and started."""
    gc.collect()
    gc.freeze()


class TopsideRunner:
    def __init__(self, node, *, slack_s: float = 0.005) -> None:
        self.node = node
        self.period_s = node.control_period_s
        self.slack_s = slack_s
        self.stop_event = threading.Event()
        self.compute_s: list[float] = []
        self.input_gaps = 0
        self.errors = 0
        self.ticks = 0
        self.window_s = (0.0, 0.0)
        """(start, end of the last tick) of the run on the monotonic clock."""

    def stop(self) -> None:
        self.stop_event.set()
        self.node.wake.set()

    def run(self, duration_s: float | None = None) -> None:
        start = time.monotonic()
        self.window_s = (start, start)
        last: float | None = None
        wake = self.node.wake
        while not self.stop_event.is_set():
            wake.wait(self.period_s)
            wake.clear()
            now = time.monotonic()
            if duration_s is not None and now - start > duration_s:
                break
            try:
                self.node.tick(now)
            except Exception:
                self.errors += 1
                log.exception("topside tick raised (error %d); going on", self.errors)
            end = time.monotonic()
            self.ticks += 1
            if len(self.compute_s) < 1_000_000:
                self.compute_s.append(end - now)
            if last is not None and now - last > self.period_s + self.slack_s:
                self.input_gaps += 1
            last = now
            self.window_s = (start, end)

    def summary(self) -> dict[str, float]:
        c = np.asarray(self.compute_s) * 1e3 if self.compute_s else np.array([np.nan])
        samples = self.node.latency.e2e_ns
        e2e = np.asarray(samples, dtype=float) / 1e6 if samples else np.array([np.nan])
        late = int(np.sum(e2e > self.period_s * 1e3))
        return {
            "ticks": self.ticks,
            "errors": self.errors,
            "missed_deadlines": late + self.node.latency.batches_skipped,
            "late_writes": late,
            "batches_skipped": self.node.latency.batches_skipped,
            "batches_superseded": self.node.latency.batches_superseded,
            "input_gaps": self.input_gaps,
            "e2e_ms_max": float(np.max(e2e)),
            "missed_spans_s": self.node.latency.missed_spans_s,
            "window_s": self.window_s,
            "tick_ms_p50": float(np.percentile(c, 50)),
            "tick_ms_p99": float(np.percentile(c, 99)),
            "e2e_ms_p50": float(np.percentile(e2e, 50)),
            "e2e_ms_p99": float(np.percentile(e2e, 99)),
            "e2e_samples": len(self.node.latency.e2e_ns),
            "writes": self.node.writes,
        }

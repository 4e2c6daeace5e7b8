"""One runtime for hardware, twin and tests (docs/DESIGN.md, the runtime).

A node is a step machine with ``tick(now_s)``. :class:`RealTimeRunner` calls it at a fixed rate
against the monotonic clock, measuring each period and counting overruns; :class:`LockstepRunner`
calls a list of steps in virtual time, as fast as the machine goes, deterministically. The node code
is the same in both. (It lives beside the transports because both node packages use it and may
depend on nothing but ``protocol`` and ``firmware_bridge``.)
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

Tick = Callable[[float], None]


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT or SIGTERM while the block runs (the previous handlers restored after).

    Example: ``with stop_on_signals() as stop: stop.wait(1.0)`` returns early on Ctrl-C.

    The main thread must wait on it in slices (as :func:`wait_until_stopped` does), never with
    ``stop.wait()`` alone: the kernel may hand the signal to another thread, and Python then runs the
    handler only when the main thread next wakes, which an untimed wait never does.
    """
    stop = threading.Event()

    def handler(signum: int, frame: object) -> None:
        log.info("received %s, stopping", signal.Signals(signum).name)
        stop.set()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def wait_until_stopped(stop: threading.Event, poll_s: float = 0.2) -> None:
    """Block the main thread until ``stop`` is set, waking every ``poll_s`` so that signal handlers run."""
    while not stop.wait(poll_s):
        pass


@dataclass
class RunnerStats:
    """Measured timing of a real-time runner (seconds)."""

    ticks: int = 0
    overruns: int = 0
    max_lateness_s: float = 0.0
    _compute_s: list[float] = field(default_factory=list, repr=False)
    _period_s: list[float] = field(default_factory=list, repr=False)
    overrun_spans_s: list[tuple[float, float]] = field(default_factory=list, repr=False)
    """(start, end) on the runner's clock of each overrun, from the tick's due time to its end (first 1000)."""
    keep: int = 100_000

    def record(self, compute_s: float, period_s: float | None) -> None:
        self.ticks += 1
        if len(self._compute_s) < self.keep:
            self._compute_s.append(compute_s)
            if period_s is not None:
                self._period_s.append(period_s)

    def summary(self) -> dict[str, float]:
        def pct(values: list[float], p: float) -> float:
            return float(np.percentile(values, p)) if values else float("nan")

        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "compute_ms_p50": pct(self._compute_s, 50) * 1e3,
            "compute_ms_p99": pct(self._compute_s, 99) * 1e3,
            "period_ms_p50": pct(self._period_s, 50) * 1e3,
            "period_ms_p99": pct(self._period_s, 99) * 1e3,
            "max_lateness_ms": self.max_lateness_s * 1e3,
        }


class RealTimeRunner:
    """Calls ``tick(now_s)`` every ``1 / rate_hz`` seconds of the monotonic clock until ``stop()``.

    A tick that ends after the next one was due is an overrun: it is counted and logged, and the
    schedule skips ahead rather than bursting to catch up (a late control cycle is never doubled).
    An exception in ``tick`` is logged and counted, and the loop goes on: a node must not die of
    one bad cycle.
    """

    def __init__(self, tick: Tick, rate_hz: float, *, name: str = "node",
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.tick = tick
        self.period_s = 1.0 / rate_hz
        self.name = name
        self.clock = clock
        self.stats = RunnerStats()
        self.errors = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def run(self, duration_s: float | None = None) -> RunnerStats:
        """Run in this thread until ``stop()`` or for ``duration_s``."""
        start = self.clock()
        due = start
        last: float | None = None
        while not self._stop.is_set():
            now = self.clock()
            if duration_s is not None and now - start >= duration_s:
                break
            try:
                self.tick(now)
            except Exception:
                self.errors += 1
                log.exception("%s: tick raised (error %d); going on", self.name, self.errors)
            end = self.clock()
            self.stats.record(end - now, None if last is None else now - last)
            last = now
            due += self.period_s
            if end > due:
                lateness = end - due
                self.stats.overruns += 1
                if len(self.stats.overrun_spans_s) < 1000:
                    self.stats.overrun_spans_s.append((due - self.period_s, end))
                self.stats.max_lateness_s = max(self.stats.max_lateness_s, lateness)
                missed = int(lateness // self.period_s) + 1
                due += missed * self.period_s
                log.debug("%s: overrun by %.2f ms", self.name, lateness * 1e3)
            self._stop.wait(max(0.0, due - self.clock()))
        return self.stats

    def start(self) -> threading.Thread:
        """Run on a background thread (daemon); ``stop()`` ends it."""
        self._thread = threading.Thread(target=self.run, name=f"{self.name}-runner", daemon=True)
        self._thread.start()
        return self._thread

    def join(self, timeout_s: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout_s)


class LockstepRunner:
    """Advances virtual time in steps of ``dt_s``, calling each registered step in order.

    Steps are ``(period_s, fn(now_s))``: a step runs whenever virtual time has reached its next due
    time, so a 100 Hz IMU node and a 50 Hz controller interleave exactly as in real time.
    """

    def __init__(self, dt_s: float) -> None:
        if not dt_s > 0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        self.dt_s = dt_s
        self.now_s = 0.0
        self._steps: list[list] = []  # [period_s, next_due_s, fn]
        self._ticks = 0

    def add(self, fn: Tick, period_s: float | None = None, *, phase_s: float = 0.0) -> None:
        self._steps.append([period_s or self.dt_s, self.now_s + phase_s, fn])

    def retime(self, fn: Tick, period_s: float, *, like: Tick) -> None:
        """Give step ``fn`` the period ``period_s`` and the next due time of step ``like`` (so from now on
        both run at the same instants, in their order of registration)."""
        # == not `is`: a bound method is a new object at every attribute access, equal to the one added.
        step = next((entry for entry in self._steps if entry[2] == fn), None)
        other = next((entry for entry in self._steps if entry[2] == like), None)
        if step is None or other is None:
            raise ValueError("retime: both steps must have been added to this runner")
        step[0], step[1] = period_s, other[1]

    def due_now(self, fn: Tick) -> bool:
        """Step ``fn`` runs in the current base step (asked by a step registered before it)."""
        entry = next((entry for entry in self._steps if entry[2] == fn), None)
        if entry is None:
            raise ValueError("due_now: the step must have been added to this runner")
        return self.now_s + 1e-9 >= entry[1]

    def step(self) -> None:
        """One base step: run every due step at the current time, then advance the clock by ``dt_s``."""
        now = self.now_s
        eps = 1e-9
        for entry in self._steps:
            if now + eps >= entry[1]:
                entry[2](now)
                entry[1] += entry[0]
        self._ticks += 1
        self.now_s = self._ticks * self.dt_s

    def run_for(self, duration_s: float, until: Callable[[], bool] | None = None) -> None:
        end = self.now_s + duration_s - 1e-9
        while self.now_s < end:
            self.step()
            if until is not None and until():
                return

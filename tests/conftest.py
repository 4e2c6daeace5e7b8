"""Shared test helpers: free loopback ports, waiting on conditions with deadlines, the PCC twin's plant."""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from lab.launch import free_port
from lab.yardstick import yardstick_s
from sim.plant import Plant

__all__ = ["free_port", "pcc_plant", "wait_for"]

_YARDSTICK_MS: list[float] = []


def _is_controller(config: pytest.Config) -> bool:
    return not hasattr(config, "workerinput")  # an xdist worker has it; the process that reports does not


def pytest_sessionstart(session: pytest.Session) -> None:
    if _is_controller(session.config):
        _YARDSTICK_MS.append(yardstick_s() * 1e3)


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    """The machine's speed beside the suite's time (these machines vary ~3x from day to day): the best of 3
    bare loops of 10^6 additions, before and after the run."""
    if _is_controller(config) and _YARDSTICK_MS:
        after_ms = yardstick_s() * 1e3
        terminalreporter.write_line(f"yardstick (10^6 additions): {_YARDSTICK_MS[0]:.0f} ms before the run, "
                                    f"{after_ms:.0f} ms after")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The tests marked ``slow`` run first: pytest-xdist hands out the first quarter of the tests round-robin,
    so the long ones start on both workers at once and the short ones fill in after, instead of one long test
    starting last beside an idle worker."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


def wait_for(condition: Callable[[], object], timeout_s: float = 5.0, what: str = "condition",
             poll_s: float = 0.005) -> object:
    """Poll ``condition`` until it returns a truthy value; fail the test after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)


@pytest.fixture
def port() -> int:
    return free_port()


def pcc_plant(data: dict | None = None) -> Plant:
    """The plant file ``data`` on the arc-chain twin (``model = "pcc"``, sim.mechanics), whatever the default
    model, and without the magnetometers' heading distortion unless ``data`` gives it: the conditions the
    thresholds of these tests were measured in (the ideal, fast twin), for the tests of that twin's physics and
    of the topside's logic. Example: ``pcc_plant({"seed": 3}).model`` -> ``'pcc'``."""
    data = dict(data or {})
    data["imu"] = {"heading_distortion_deg": 0.0, **data.get("imu", {})}
    return Plant.from_dict({"model": "pcc", **data})

"""Shared test helpers: free loopback ports and waiting on conditions with deadlines."""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from lab.launch import free_port

__all__ = ["free_port", "wait_for"]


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

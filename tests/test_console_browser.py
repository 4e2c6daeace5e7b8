"""The console in a real headless Chromium (Playwright) against the split system over Zenoh on 127.0.0.1:
router, ``arm-twin``, ``subsea-node --sim``, ``topside run --sim --auto-zero``, and ``python -m console.cli``.

One test function (one browser start-up, one system start-up): the page says "no arm" until the system
comes up, draws the arm (a screenshot; into docs/console.png with UPDATE_SCREENSHOT=1), sends nothing while
"Enable commands" is off, then
holds, runs and steers the arm to a tip target that the twin's true tip reaches within 10 mm; meanwhile a
second tab (a second viser client, as a second operator's browser is) sees the arm with its own switch off, and
closing it sends nothing; a malformed target
sends nothing and an unreachable one shows the topside's refusal. With ``-s`` it prints each step's time.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import free_port, wait_for

from lab.launch import SplitSystem
from protocol import ArmState, Event, ModeCommand, ProtocolError, Setpoint, SimTruth, decode, keys

pytestmark = [pytest.mark.system, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
ARM = "con1"
TARGET_M = (0.2, 0.1, 0.9)
NOT_ARMED = "Commands are disabled: tick"
SCENE_HZ = 2.0
"""The 3-D view's rate here (default 25 Hz): without a GPU, software WebGL at 25 Hz makes each Playwright action
take seconds on a 2-core machine (measured 1.8 s per click at 25 Hz, 0.3 s at 1 Hz)."""
VIEWPORT = {"width": 1100, "height": 700} if os.environ.get("UPDATE_SCREENSHOT") else {"width": 600, "height": 400}
"""The README's screenshot at its size; a test run at a third of the pixels (software WebGL draws every pixel on
the CPU: measured 43-54 s for this test alone at 1100 x 700 and 5 Hz, 23 s at 600 x 400 and 2 Hz)."""
STEP_S = 45.0
"""Deadline of each step on this slow, shared machine (the steps take a few seconds each)."""

if not os.path.exists(CHROMIUM):
    pytest.skip(f"{CHROMIUM} is not installed (apt-get install chromium)", allow_module_level=True)
from playwright import sync_api  # noqa: E402 (only where the browser is)


class Traffic:
    """The latest ArmState and SimTruth, every Event and every command, as seen on the key space."""

    def __init__(self, transport):
        self.lock = threading.Lock()
        self.state: ArmState | None = None
        self.truth: SimTruth | None = None
        self.commands: list[tuple[str, object]] = []
        self.events: list[Event] = []
        for key in (keys.state(ARM), keys.sim(ARM, "truth"), keys.event(ARM), keys.arm(ARM) + "/cmd/**"):
            transport.subscribe(key, self._on)

    def _on(self, sample):
        try:
            message = decode(sample.payload)
        except ProtocolError:
            message = sample.payload
        with self.lock:
            if isinstance(message, ArmState):
                self.state = message
            elif isinstance(message, SimTruth):
                self.truth = message
            elif isinstance(message, Event):
                self.events.append(message)
            else:
                self.commands.append((sample.key, message))

    def mode(self) -> str | None:
        with self.lock:
            return None if self.state is None else self.state.mode

    def sent(self) -> list[tuple[str, object]]:
        with self.lock:
            return list(self.commands)

    def true_tip_error_m(self) -> float:
        with self.lock:
            return math.inf if self.truth is None else math.dist(self.truth.tip_xyz_m, TARGET_M)


def viser_node(page, name: str) -> bool:
    # viser's own end-to-end tests wait on this hook (an internal of the pinned viser version).
    return page.evaluate(f"() => Boolean(window.__viserMutable && window.__viserMutable.nodeRefFromName"
                         f" && window.__viserMutable.nodeRefFromName[{name!r}])")


def text_field(page, label: str):
    # A viser text field is not labelled for accessibility: its input follows the label's text.
    return page.get_by_text(label, exact=True).locator("xpath=following::input[1]")


def test_console_commands_the_arm_from_a_real_browser(tmp_path):
    system = SplitSystem(arm_id=ARM, workdir=tmp_path / "system")
    port = free_port()
    console_log = open(tmp_path / "console.log", "wb")  # noqa: SIM115 (closed in finally)
    console = subprocess.Popen(
        [sys.executable, "-m", "console.cli", "--port", str(port), "--arm-id", ARM, "--connect", system.endpoint,
         "--scene-hz", str(SCENE_HZ)],
        cwd=ROOT, stdout=console_log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    transport = None
    started = time.monotonic()

    def step(what: str) -> None:  # progress with times, shown with -s or when the test fails
        print(f"{time.monotonic() - started:6.1f} s  {what}", flush=True)
    try:
        with sync_api.sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_context(viewport=VIEWPORT).new_page()
            url = f"http://127.0.0.1:{port}/"

            def page_loads():
                try:
                    page.goto(url, timeout=5_000)
                    return True
                except sync_api.Error:
                    return False

            wait_for(page_loads, STEP_S, "the console's page", poll_s=0.2)
            step('page loaded')
            # Nothing answers yet: the page says so, and the console keeps trying.
            page.get_by_text("no arm").first.wait_for(timeout=STEP_S * 1e3)
            step('"no arm" shown')
            system.start()
            transport = system.client()
            traffic = Traffic(transport)
            step('system started')
            page.get_by_text("ACTIVE", exact=True).first.wait_for(timeout=STEP_S * 1e3)
            step('ACTIVE shown')
            wait_for(lambda: viser_node(page, "/arm/estimate/backbone") and viser_node(page, "/arm/truth/backbone"),
                     STEP_S, "the estimated and true arm drawn", poll_s=0.1)
            notice = page.locator(".mantine-Notification-closeButton")  # "Software WebGL rendering detected"
            if notice.count():
                notice.first.click()
            (ROOT / "docs").mkdir(exist_ok=True)
            # The screenshot of the README: written into docs/ when asked (UPDATE_SCREENSHOT=1), else beside
            # the test's other files, so a test run leaves the repository as it was.
            shot = ROOT / "docs" / "console.png" if os.environ.get("UPDATE_SCREENSHOT") else tmp_path / "console.png"
            page.screenshot(path=str(shot))
            assert shot.stat().st_size > 10_000
            step('arm drawn, screenshot saved')

            # Disarmed (every new page): a click sends nothing.
            armed = page.get_by_label("Enable commands")
            assert not armed.is_checked()
            page.get_by_role("button", name="Hold").click()
            page.get_by_text(NOT_ARMED).first.wait_for(timeout=STEP_S * 1e3)
            assert traffic.sent() == []
            step('a disarmed Hold sent nothing')

            # Armed: Hold, then Run, reach the arm's state.
            armed.check()
            page.get_by_role("button", name="Hold").click()
            wait_for(lambda: traffic.mode() == "HOLD", STEP_S, "HOLD on arm/<id>/state after Hold", poll_s=0.05)
            step('HOLD')
            key, hold = traffic.sent()[0]
            assert key == keys.cmd_mode(ARM) and isinstance(hold, ModeCommand) and hold.mode == "hold"
            assert hold.src.startswith("console:")
            page.get_by_role("button", name="Run").click()
            wait_for(lambda: traffic.mode() == "ACTIVE", STEP_S, "ACTIVE after Run", poll_s=0.05)
            step('ACTIVE again')

            # A tip target: the twin's true tip arrives within 10 mm.
            target = text_field(page, "Tip target (m)")
            target.fill(" ".join(str(v) for v in TARGET_M))
            target.press("Enter")
            page.get_by_role("button", name="Go to target").click()
            wait_for(lambda: len(traffic.sent()) == 3, STEP_S, "the set-point on arm/<id>/cmd/setpoint", poll_s=0.05)

            # While the arm moves: a second tab (small: its rendering costs CPU) sees the same arm with its
            # own switch off (this one's is on); closing it sends nothing.
            other = page.context.new_page()  # a tab of its own (its own viser client), the bundle cached
            other.set_viewport_size({"width": 320, "height": 240})
            other.goto(url)
            other.get_by_text("Mode", exact=False).first.wait_for(timeout=STEP_S * 1e3)
            page.get_by_text("Browsers connected: 2").first.wait_for(timeout=STEP_S * 1e3)
            assert not other.get_by_label("Enable commands").is_checked() and armed.is_checked()
            other.close()
            page.get_by_text("Browsers connected: 1").first.wait_for(timeout=STEP_S * 1e3)
            step("a second browser came and went")

            wait_for(lambda: traffic.true_tip_error_m() < 0.010, STEP_S, "the true tip within 10 mm of the target",
                     poll_s=0.1)
            step("the true tip within 10 mm of the target")
            sent = traffic.sent()
            assert [k for k, _ in sent] == [keys.cmd_mode(ARM), keys.cmd_mode(ARM), keys.cmd_setpoint(ARM)]
            assert sent[2][1].kind == "task" and sent[2][1].t_d_m == list(TARGET_M)

            # Malformed: one line of error, nothing sent. Unreachable: the topside's reason on the page.
            count = len(traffic.sent())
            target.fill("0.2 0.1")
            target.press("Enter")
            page.get_by_role("button", name="Go to target").click()
            page.get_by_text("Not sent: tip target needs 3 numbers").first.wait_for(timeout=STEP_S * 1e3)
            assert len(traffic.sent()) == count
            target.fill("0 0 2")
            target.press("Enter")
            page.get_by_role("button", name="Go to target").click()
            page.get_by_text("setpoint_rejected", exact=True).first.wait_for(timeout=STEP_S * 1e3)
            assert isinstance(traffic.sent()[-1][1], Setpoint)
            browser.close()
        step("refusal shown: done")
    except BaseException:
        console_log.flush()
        logs = [("console", tmp_path / "console.log")] + [(n, m.log_path) for n, m in system.processes.items()]
        for name, log in logs:
            text = log.read_text(errors="replace") if log.exists() else ""
            print(f"--- {name} (last 3000 characters) ---\n{text[-3000:]}")
        raise
    finally:
        if transport is not None:
            transport.close()
        console.terminate()
        try:
            console.wait(10)
        except subprocess.TimeoutExpired:
            console.kill()
            console.wait(5)
        console_log.close()
        codes = system.stop()
        system.close()
    output = (tmp_path / "console.log").read_text(errors="replace")
    assert console.returncode == 0 and "Traceback" not in output, output[-3000:]
    assert codes["topside"] == 0

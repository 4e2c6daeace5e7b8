"""The console: a viser server, the arm's feed, the command sender, the shared view and status, and one
panel per browser.

:class:`Console` does no I/O in its constructor. :meth:`Console.start` starts the web server, then a
link thread that opens the transport (retrying every ``retry_s`` while it cannot), and a refresh thread
that draws the scene at ``scene_hz`` and the status at ``status_hz``. :meth:`Console.close` is idempotent.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import viser

from console.colors import TensionLimits
from console.commands import CommandSender
from console.feed import ArmFeed, FeedSnapshot
from console.panel import ClientPanel
from console.status import StatusBoard
from console.view import SceneView
from pcc import ArmGeometry
from protocol.runtime import wait_until_stopped
from protocol.transport import Transport

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ConsoleConfig:
    """What the console serves and for which arm. Rates in hertz, times in seconds."""

    arm_id: str = "arm0"
    host: str = "127.0.0.1"
    port: int = 8080
    geometry: ArmGeometry = field(default_factory=ArmGeometry.paper)
    limits: TensionLimits = field(default_factory=TensionLimits)
    theta_max_deg: float = 90.0
    scene_hz: float = 25.0
    status_hz: float = 4.0
    retry_s: float = 2.0


class Console:
    """The operator console for one arm; ``open_transport()`` opens the transport (may raise
    ``ConnectionError``, then it is retried).

    Example::

        with Console(ConsoleConfig(arm_id="arm0"), lambda: open_transport("zenoh:?connect=...")) as console:
            console.wait()      # until close() from another thread or a signal handler
    """

    def __init__(self, config: ConsoleConfig, open_transport: Callable[[], Transport]) -> None:
        self.config = config
        self._open_transport = open_transport
        self.feed = ArmFeed(config.arm_id)
        self.server: viser.ViserServer | None = None
        self.transport: Transport | None = None
        self.sender: CommandSender | None = None
        self.link_problem = "opening the transport"
        self.panels: dict[int, ClientPanel] = {}
        self._view: SceneView | None = None
        self._status: StatusBoard | None = None
        self._commands_folder = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._closed = False

    @property
    def port(self) -> int:
        """The port served on: viser takes the next free one when the configured port is taken."""
        return self.server.get_port() if self.server is not None else self.config.port

    @property
    def url(self) -> str:
        return f"http://{self.config.host}:{self.port}"

    # Lifecycle ----------------------------------------------------------------------------------------
    def start(self) -> Console:
        cfg = self.config
        self.server = viser.ViserServer(host=cfg.host, port=cfg.port, label=f"arm {cfg.arm_id}", verbose=False)
        # No share button, and a client asking for a share URL anyway (viser would open a public tunnel to
        # its relay) is refused: the console stays on the network it was bound to.
        self.server.gui.configure_theme(control_width="large", show_share_button=False)
        self.server.request_share_url = self._refuse_share_url
        self._view = SceneView(self.server.scene, cfg.geometry, cfg.limits)
        self._view.setup()
        self._status = StatusBoard(self.server.gui, cfg.arm_id, cfg.geometry.tendons_per_segment, cfg.limits)
        self._status.setup()
        self._commands_folder = self.server.gui.add_folder("Commands", order=0)
        self.server.initial_camera.position = (0.9, -0.9, 0.85)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.45)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        for target, name in ((self._link, "console-link"), (self._refresh, "console-refresh")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        if self.port != cfg.port:
            log.warning("port %d is taken: serving on %d", cfg.port, self.port)
        log.info("console for arm %s on %s", cfg.arm_id, self.url)
        return self

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until :meth:`close` (True) or ``timeout_s`` (False). Without a timeout it wakes every 0.2 s, so
        that a signal handler on the main thread runs (``protocol.runtime.wait_until_stopped``)."""
        if timeout_s is not None:
            return self._stop.wait(timeout_s)
        wait_until_stopped(self._stop)
        return True

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        for thread in self._threads:
            thread.join()
        self.feed.close()
        if self.transport is not None:
            self.transport.close()
        if self.server is not None:
            self.server.stop()
        log.info("console closed")

    def __enter__(self) -> Console:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @staticmethod
    def _refuse_share_url(*_args: object, **_kwargs: object) -> None:
        log.warning("a browser asked for a public share URL: refused")
        return None

    # Browsers -----------------------------------------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        panel = ClientPanel(client, self._commands_folder, lambda: self.sender, self.feed.snapshot,
                            self.config.geometry, theta_max_deg=self.config.theta_max_deg).build()
        with self._lock:
            self.panels[client.client_id] = panel
        log.info("browser %d connected", client.client_id)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        # Nothing is sent: a closed page leaves the arm as it was.
        with self._lock:
            self.panels.pop(client.client_id, None)
        log.info("browser %d disconnected", client.client_id)

    # Threads ------------------------------------------------------------------------------------------
    def _link(self) -> None:
        while not self._stop.is_set():
            try:
                transport = self._open_transport()
            except (ConnectionError, OSError) as exc:
                problem = f"cannot open the transport ({exc})"
                (log.debug if problem == self.link_problem else log.warning)(
                    "%s; retrying every %g s", problem, self.config.retry_s)
                self.link_problem = problem
                self._stop.wait(self.config.retry_s)
                continue
            self.transport = transport
            self.feed.attach(transport)
            self.sender = CommandSender(transport, self.config.arm_id)
            self.link_problem = ""
            return

    def _refresh(self) -> None:
        scene_period = 1.0 / self.config.scene_hz
        status_every = max(1, round(self.config.scene_hz / self.config.status_hz))
        tick = 0
        next_at = time.monotonic()
        last_failure = ""
        while not self._stop.is_set():
            snap: FeedSnapshot = self.feed.snapshot()
            try:
                with self.server.atomic():
                    self._view.update(snap)
                if tick % status_every == 0:
                    self._status.update(snap, link_problem=self.link_problem, view_problem=self._view.problem,
                                        browsers=len(self.panels))
            except Exception as exc:  # a drawing bug must not end the page's updates
                if repr(exc) != last_failure:  # once per distinct failure, not 25 times a second
                    log.exception("console refresh failed")
                    last_failure = repr(exc)
            tick += 1
            next_at = max(next_at + scene_period, time.monotonic())
            self._stop.wait(next_at - time.monotonic())

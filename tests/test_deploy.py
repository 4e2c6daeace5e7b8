"""deploy/: every Zenoh configuration parses and starts; TLS and access control hold on 127.0.0.1.

Endpoints and certificate paths of the deploy/ files are placeholders; the tests override them with
ZenohOptions (the same mechanism as ``--listen``/``--connect``/``--cfg``) and keep everything else.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh
from conftest import free_port, wait_for

from protocol import Setpoint, decode, keys
from protocol.messages import ImuBatch, ImuSample
from protocol.zenoh_transport import ZenohOptions, ZenohTransport

ROOT = Path(__file__).resolve().parents[1]
ZENOH_DIR = ROOT / "deploy" / "zenoh"
ARM = "sec"
FAIL_FAST = (("connect/timeout_ms", "1500"), ("connect/exit_on_failure", "true"))
ANSI = re.compile(r"\x1b\[[0-9;]*m")

pytestmark = pytest.mark.system


def config_path(name: str) -> str:
    return str(ZENOH_DIR / name)


def test_every_deploy_config_parses_with_the_expected_mode_and_lease():
    files = sorted(ZENOH_DIR.glob("*.json5"))
    assert len(files) == 7
    for path in files:
        config = zenoh.Config.from_file(str(path))  # raises on any key zenoh 1.10 does not know
        mode = json.loads(config.get_json("mode"))
        assert mode == ("router" if path.name.startswith("router") else
                        "peer" if "peer" in path.name else "client"), path.name
        assert json.loads(config.get_json("scouting/multicast/enabled")) is False, path.name
        assert json.loads(config.get_json("transport/link/tx/lease")) == 1000, path.name
        assert json.loads(config.get_json("transport/link/tx/keep_alive")) == 4, path.name
    secured = zenoh.Config.from_file(config_path("router-topside-tls.json5"))
    acl = json.loads(secured.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"


def test_plain_router_and_clients_start_and_carry_imu_data():
    port = free_port()
    router = ZenohOptions(mode="router", config_file=config_path("router-topside.json5"),
                          listen=(f"tcp/127.0.0.1:{port}",))
    endpoint = (f"tcp/127.0.0.1:{port}",)
    with zenoh.open(router.to_config()):
        subsea = ZenohTransport(ZenohOptions(mode="client", config_file=config_path("subsea-client.json5"),
                                             connect=endpoint, extra=FAIL_FAST))
        topside = ZenohTransport(ZenohOptions(mode="peer", config_file=config_path("topside-peer.json5"),
                                              connect=endpoint, listen=("tcp/127.0.0.1:0",)))
        with subsea, topside:
            got = []
            topside.subscribe(keys.imu(ARM), lambda r: got.append(decode(r.payload)))
            batch = ImuBatch(seq=1, src="subsea-test", sensors=[ImuSample(id=0, w=1.0)])
            wait_for(lambda: subsea.publish(keys.imu(ARM), batch) or got, timeout_s=10, what="imu via router",
                     poll_s=0.05)
            assert got[0] == batch


# TLS and access control ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed (apt-get install openssl)")
    out = tmp_path_factory.mktemp("certs")
    subprocess.run(["bash", str(ROOT / "deploy" / "certs" / "make-test-ca.sh"), str(out)], check=True,
                   capture_output=True, timeout=60)
    return out


class Router:
    """``topside router`` with the TLS/ACL deploy config in a subprocess; its Zenoh log in a file."""

    def __init__(self, certs: Path, log_dir: Path) -> None:
        self.port = free_port()
        self.endpoint = f"tls/127.0.0.1:{self.port}"
        self.log_path = log_dir / "router.log"
        tls = {"root_ca_certificate": "ca.pem", "listen_private_key": "router-key.pem",
               "listen_certificate": "router.pem", "connect_private_key": "router-key.pem",
               "connect_certificate": "router.pem"}
        cfg = [arg for key, name in tls.items()
               for arg in ("--cfg", f"transport/link/tls/{key}:{json.dumps(str(certs / name))}")]
        env = dict(os.environ, RUST_LOG="info,zenoh::net::routing::interceptor::access_control=trace")
        self._log = open(self.log_path, "w")  # noqa: SIM115 (closed in stop())
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "recording.cli", "router", "--config",
             config_path("router-topside-tls.json5"), "--listen", self.endpoint, *cfg],
            cwd=ROOT, env=env, stdout=self._log, stderr=subprocess.STDOUT)
        wait_for(lambda: "listening on" in self.log(), timeout_s=15, what="router start")

    def log(self) -> str:
        return ANSI.sub("", self.log_path.read_text())

    def stop(self) -> int:
        self.proc.terminate()
        code = self.proc.wait(timeout=15)
        self._log.close()
        return code


@pytest.fixture(scope="module")
def router(certs, tmp_path_factory):
    r = Router(certs, tmp_path_factory.mktemp("router"))
    yield r
    assert r.stop() == 0  # SIGTERM stops it cleanly
    assert "router stopped" in r.log()


def tls_client(certs: Path, router: Router, config: str, identity: str, mode: str) -> ZenohTransport:
    extra = (("transport/link/tls/root_ca_certificate", json.dumps(str(certs / "ca.pem"))),
             ("transport/link/tls/connect_private_key", json.dumps(str(certs / f"{identity}-key.pem"))),
             ("transport/link/tls/connect_certificate", json.dumps(str(certs / f"{identity}.pem"))),
             *FAIL_FAST)
    return ZenohTransport(ZenohOptions(mode=mode, config_file=config_path(config), connect=(router.endpoint,),
                                       extra=extra))


def setpoint(src: str, setpoint_id: int) -> Setpoint:
    return Setpoint(seq=setpoint_id, src=src, id=setpoint_id, kind="config", q_d=[0.0, 0.2])


def test_only_the_operator_identity_gets_a_setpoint_to_the_topside(certs, router):
    topside = tls_client(certs, router, "topside-peer-tls.json5", "topside", "peer")
    operator = tls_client(certs, router, "operator-client-tls.json5", "operator", "client")
    subsea = tls_client(certs, router, "subsea-client-tls.json5", "subsea", "client")
    with topside, operator, subsea:
        setpoints, imu = [], []
        topside.subscribe(keys.cmd_setpoint(ARM),
                          lambda r: setpoints.append((decode(r.payload).src, decode(r.payload).id)))
        topside.subscribe(keys.imu(ARM), lambda r: imu.append(decode(r.payload).src))
        # The operator's set-point gets through (retry until the subscription has propagated; retries still in
        # flight may arrive more than once, so later checks look for a set-point by id, never count them).
        wait_for(lambda: operator.publish(keys.cmd_setpoint(ARM), setpoint("operator", 1)) or setpoints,
                 timeout_s=10, what="operator set-point", poll_s=0.05)
        # A properly certified node without the operator identity: its set-points are dropped by the router.
        for i in range(5):
            subsea.publish(keys.cmd_setpoint(ARM), setpoint("subsea", 100 + i))
        # Barrier: an allowed message sent after them on the same link and priority arrives after them.
        batch = ImuBatch(seq=1, src="subsea", sensors=[ImuSample(id=0, w=1.0)])
        subsea.publish(keys.imu(ARM), batch, reliable=True)
        wait_for(lambda: imu, timeout_s=10, what="subsea imu (allowed)")
        # And the operator may not publish IMU data.
        operator.publish(keys.imu(ARM), ImuBatch(seq=2, src="operator", sensors=[]), reliable=True)
        operator.publish(keys.cmd_setpoint(ARM), setpoint("operator", 2))
        wait_for(lambda: ("operator", 2) in setpoints, timeout_s=10, what="second operator set-point")
    assert {src for src, _ in setpoints} == {"operator"} and imu == ["subsea"]
    log = router.log()
    # The router's ACL trace names the identity and what it was refused (zenoh logs it at TRACE level).
    def logged(identity: str, verdict: str, key: str) -> bool:
        pattern = rf"CertCommonName\({identity}\).* is {verdict} to Put \(ingress\) on {key}\n"
        return re.search(pattern, log) is not None

    assert logged("subsea", "unauthorized", keys.cmd_setpoint(ARM))
    assert logged("operator", "unauthorized", keys.imu(ARM))
    assert logged("operator", "authorized", keys.cmd_setpoint(ARM))


def test_plain_tcp_client_cannot_connect_to_the_tls_listener(router):
    plain = ZenohOptions(mode="client", config_file=config_path("subsea-client.json5"),
                         connect=(f"tcp/127.0.0.1:{router.port}",), extra=FAIL_FAST)
    with pytest.raises(ConnectionError):
        ZenohTransport(plain)
    wait_for(lambda: "InvalidContentType" in router.log(), timeout_s=5, what="TLS error in the router log")


def test_client_with_a_certificate_from_another_ca_is_refused(certs, router):
    with pytest.raises(ConnectionError):
        tls_client(certs, router, "operator-client-tls.json5", "rogue-operator", "client")
    wait_for(lambda: "UnknownIssuer" in router.log(), timeout_s=5, what="UnknownIssuer in the router log")


def test_client_without_a_certificate_is_refused(certs, router):
    extra = (("transport/link/tls/root_ca_certificate", json.dumps(str(certs / "ca.pem"))),
             ("transport/link/tls/enable_mtls", "false"), *FAIL_FAST)
    with pytest.raises(ConnectionError):
        ZenohTransport(ZenohOptions(mode="client", config_file=config_path("operator-client-tls.json5"),
                                    connect=(router.endpoint,), extra=extra))
    wait_for(lambda: "peer sent no certificates" in router.log(), timeout_s=5, what="no-certificate refusal")


def test_example_node_configs_load_with_the_nodes_own_loaders():
    from subsea_node.config import load_config as load_subsea
    from topside.config import load_config as load_topside

    subsea = load_subsea(ROOT / "deploy" / "examples" / "subsea-node.toml")
    topside = load_topside(ROOT / "deploy" / "examples" / "topside.toml")
    assert subsea.rate_hz == 100.0 and subsea.zenoh.lease_ms == 1000
    assert topside.servo.ids == tuple(range(1, 13)) and len(topside.load_cells.channels) == 12


def test_every_plant_file_loads_and_changes_what_its_name_says():
    from sim.plant import Plant

    files = sorted((ROOT / "deploy" / "plants").glob("*.toml"))
    plants = {f.stem: Plant.from_toml(f) for f in files}
    assert {"hard", "extreme", "inertial", "smooth", "quiet_imu"} <= set(plants)
    default = Plant()
    assert plants["inertial"].mechanics.inertia and not default.mechanics.inertia
    smooth, base = plants["smooth"].mechanics, default.mechanics
    assert smooth.friction_axial_coeff == pytest.approx(base.friction_axial_coeff / 4)
    assert list(smooth.friction_moment_Nm) == pytest.approx([v / 4 for v in base.friction_moment_Nm])
    assert plants["smooth"].imu == default.imu
    quiet = plants["quiet_imu"].imu
    assert 0.0 < quiet.noise_deg < default.imu.noise_deg / 10 and quiet.heading_drift_deg_per_min == 0.0
    assert plants["quiet_imu"].mechanics == default.mechanics


def test_systemd_units_wait_for_the_network_and_restart():
    units = sorted((ROOT / "deploy" / "systemd").glob("*.service"))
    assert [u.name for u in units] == ["subsea-node.service", "topside.service", "zenoh-router.service"]
    for unit in units:
        text = unit.read_text()
        assert re.search(r"^After=.*\bnetwork-online\.target\b", text, re.M), unit.name
        assert re.search(r"^Restart=(always|on-failure)$", text, re.M), unit.name
        assert re.search(r"^ExecStart=\S+", text, re.M), unit.name

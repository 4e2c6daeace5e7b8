"""Viewer channels of a recording (recording/foxglove.py): what Foxglove would read, decoded with the ``mcap``
reader and ``mcap-protobuf-support``, against the recorded raw messages.

A lockstep run of the whole system (twin, subsea node, topside on loop://, virtual time) is recorded with
``foxglove=True``: every ArmState has a SceneUpdate holding its backbone, the true frame chain ends at the
twin's true tip, the JSON channels validate against their schemas, the raw channels read back as before.
``topside record --from-mcap`` converts a raw-only recording into the same.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import pcc_plant
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from lab.harness import LockstepSystem
from pcc import ArmGeometry
from pcc.rotations import quaternion_to_rotation
from protocol import ArmState, Event, SimTruth, decode, keys
from recording.foxglove import VIEWER_TOPIC_PREFIX, ViewerChannels, tension_rgba
from recording.recorder import Recorder, RecordingReport, RecordingWriter, json_schema, read_recording
from recording.replay import replay

ROOT = Path(__file__).resolve().parents[1]

try:
    import jsonschema
except ImportError:  # the small validator below covers what these schemas use
    jsonschema = None


def validator(schema: dict):
    """A function raising on an instance that ``schema`` rejects: jsonschema's (the schema checked once)
    when installed, else :func:`validate`."""
    if jsonschema is None:
        return lambda instance: validate(instance, schema)
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema).validate


def validate(instance, schema: dict) -> None:
    """A validator of the JSON Schema keywords these schemas use (when jsonschema is not installed)."""
    types = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None),
             "integer": int, "number": (int, float)}
    allowed = schema.get("type")
    if allowed is not None:
        names = allowed if isinstance(allowed, list) else [allowed]
        assert any(isinstance(instance, types[n]) and not (n in ("integer", "number") and isinstance(instance, bool))
                   for n in names), (instance, allowed)
    if "enum" in schema:
        assert instance in schema["enum"]
    if "anyOf" in schema:
        errors = []
        for option in schema["anyOf"]:
            try:
                validate(instance, option)
                break
            except AssertionError as exc:
                errors.append(exc)
        else:
            raise AssertionError(errors)
    if isinstance(instance, (int, float)) and not isinstance(instance, bool):
        assert schema.get("minimum", -math.inf) <= instance <= schema.get("maximum", math.inf)
    if isinstance(instance, dict):
        for name in schema.get("required", []):
            assert name in instance, name
        props = schema.get("properties", {})
        if schema.get("additionalProperties") is False:
            assert set(instance) <= set(props), set(instance) - set(props)
        for name, value in instance.items():
            if name in props:
                validate(value, props[name])
    if isinstance(instance, list):
        assert len(instance) <= schema.get("maxItems", math.inf)
        for item in instance:
            validate(item, schema.get("items", {}))


def read_decoded(path: Path) -> dict[str, list[tuple[int, object]]]:
    """Per protobuf topic: (log time, decoded message), with one pass of the decoding reader."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        channels = reader.get_summary().channels.values()
        topics = [c.topic for c in channels if c.message_encoding == "protobuf"]
        for _schema, channel, message, decoded in reader.iter_decoded_messages(topics=topics, log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


def read_json_channels(path: Path) -> dict[str, tuple[dict, list[dict]]]:
    """Per JSON topic: (its schema, its decoded messages)."""
    out: dict[str, tuple[dict, list]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                entry = out.setdefault(channel.topic, (json.loads(schema.data), []))
                entry[1].append(json.loads(message.data))
    return out


def chain_end(transforms: dict[str, object], frame: str) -> np.ndarray:
    """The 4x4 pose of ``frame`` in its chain's root, composing FrameTransform parent -> child."""
    pose = np.eye(4)
    while frame in transforms:
        t = transforms[frame]
        rel = np.eye(4)
        r = t.rotation
        rel[:3, :3] = quaternion_to_rotation([r.w, r.x, r.y, r.z])
        rel[:3, 3] = (t.translation.x, t.translation.y, t.translation.z)
        pose = rel @ pose
        frame = t.parent_frame_id
    return pose


@pytest.fixture(scope="module")
def lockstep_recording(tmp_path_factory):
    """A viewer recording of a lockstep run: auto-zero, then a task set-point; and its arm id."""
    path = tmp_path_factory.mktemp("foxglove") / "run.mcap"
    with LockstepSystem(plant=pcc_plant()) as system:
        recorder = Recorder(system.transport, f"arm/{system.arm_id}/**", path, foxglove=True).start()
        for _ in range(50):  # auto-zero, then ACTIVE (a goal sent before the zero is replaced by it)
            system.run_for(0.1)
            if system.trace.mode and system.trace.mode[-1] == "ACTIVE":
                break
        assert system.trace.mode[-1] == "ACTIVE"
        system.goto_task([0.15, 0.1, 0.9])
        system.run_for(3.5)
        recorder.close()
        return path, system.arm_id


def test_every_state_has_a_scene_update_with_its_backbone(lockstep_recording):
    path, arm = lockstep_recording
    raw = read_recording(path).messages
    states = [(m.log_time_ns, decode(m.data, ArmState)) for m in raw if m.key == keys.state(arm)]
    assert len(states) > 100
    decoded = read_decoded(path)
    scenes = decoded[f"{VIEWER_TOPIC_PREFIX}arm/{arm}/scene"]
    assert [t for t, _ in scenes] == [t for t, _ in states]
    geometry = ArmGeometry.paper()
    truth_drawn = 0
    for (_, state), (_, scene) in zip(states, scenes, strict=True):
        entities = {e.id: e for e in scene.entities}
        assert {"estimate", "tendons", "goal"} <= set(entities)
        assert all(e.frame_id == f"{arm}/base" for e in scene.entities)
        points = np.array([(p.x, p.y, p.z) for p in entities["estimate"].lines[0].points])
        q = np.asarray(state.q).reshape(3, 2)
        # the topside's own backbone estimate where it publishes one, else the PCC backbone of its q
        measured = getattr(state, "backbone_xyz_m", [])
        expected = np.asarray(measured).reshape(-1, 3) if measured else geometry.backbone(q, 10)
        np.testing.assert_allclose(points, expected, atol=1e-9)
        assert len(entities["tendons"].lines) == geometry.n_tendons
        if state.tip_d_xyz_m:
            target = entities["goal"].spheres[0].pose.position
            np.testing.assert_allclose((target.x, target.y, target.z), state.tip_d_xyz_m, atol=1e-12)
        truth_drawn += "truth" in entities
    assert truth_drawn > 0.9 * len(states)


def test_the_true_frame_chain_ends_at_the_recorded_true_tip(lockstep_recording):
    path, arm = lockstep_recording
    raw = read_recording(path).messages
    truths = [decode(m.data, SimTruth) for m in raw if m.key == keys.sim(arm, "truth")]
    frames = [msg for _, msg in read_decoded(path)[f"{VIEWER_TOPIC_PREFIX}arm/{arm}/frames"]]
    true_chains = [f for f in frames if any(t.child_frame_id == f"{arm}/truth/tip" for t in f.transforms)]
    estimate_chains = [f for f in frames if any(t.child_frame_id == f"{arm}/estimate/tip" for t in f.transforms)]
    assert len(true_chains) == len(truths) > 100 and len(estimate_chains) > 100
    bent = 0
    for truth, chain in zip(truths, true_chains, strict=True):
        by_child = {t.child_frame_id: t for t in chain.transforms}
        assert by_child[f"{arm}/base"].parent_frame_id == "world"
        tip = chain_end(by_child, f"{arm}/truth/tip")
        np.testing.assert_allclose(tip[:3, 3], truth.tip_xyz_m, atol=1e-9)
        # The segment frames are the PCC frames of the true q.
        seg = chain_end(by_child, f"{arm}/truth/segment_3")
        np.testing.assert_allclose(seg, ArmGeometry.paper().frames(np.reshape(truth.q, (3, 2)))[3], atol=1e-9)
        bent += truth.tip_xyz_m[0] > 0.05
    assert bent > 10  # the chain follows the arm to the target, not only the straight start


def test_json_channels_validate_against_their_schemas_and_match_the_raw_messages(lockstep_recording):
    path, arm = lockstep_recording
    channels = read_json_channels(path)
    expected = {f"json/{keys.state(arm)}": ArmState, f"json/{keys.imu(arm)}": None,
                f"json/{keys.event(arm)}": Event, f"{VIEWER_TOPIC_PREFIX}arm/{arm}/tracking": None}
    assert set(expected) <= set(channels)
    for topic, (schema, messages) in channels.items():
        assert "$ref" not in json.dumps(schema), topic  # self-contained: a viewer need not resolve references
        assert messages, topic
        check = validator(schema)
        for m in messages:
            check(m)
    states = [decode(m.data, ArmState) for m in read_recording(path).messages if m.key == keys.state(arm)]
    json_states = channels[f"json/{keys.state(arm)}"][1]
    assert [s["seq"] for s in json_states] == [s.seq for s in states]
    assert json_states[-1]["tensions_N"] == states[-1].tensions_N
    tracking = channels[f"{VIEWER_TOPIC_PREFIX}arm/{arm}/tracking"][1]
    assert len(tracking) == len(states)
    final = tracking[-1]
    assert final["true_tip_error_mm"] is not None and final["true_tip_error_mm"] < 20.0
    logs = read_decoded(path)[f"{VIEWER_TOPIC_PREFIX}arm/{arm}/log"]
    events = channels[f"json/{keys.event(arm)}"][1]
    assert [log.message.split(":")[0] for _, log in logs] == [e["code"] for e in events]


def test_readers_of_the_raw_channels_ignore_the_viewer_channels(lockstep_recording):
    from protocol import open_transport

    path, arm = lockstep_recording
    contents = read_recording(path)
    assert not contents.truncated and contents.report.messages == len(contents.messages)
    assert {m.encoding for m in contents.messages} == {"msgpack"}
    assert all(m.key.startswith(f"arm/{arm}/") for m in contents.messages)
    with open_transport("loop://foxglove-replay") as bus:
        seen = []
        bus.subscribe("**", lambda r: seen.append(r.key))
        result = replay(path, bus, rate=0.0)
    assert result.messages == len(contents.messages) == len(seen)
    assert not any(k.startswith(("json/", VIEWER_TOPIC_PREFIX)) for k in seen)


def test_from_mcap_converts_an_old_raw_recording(lockstep_recording, tmp_path):
    path, arm = lockstep_recording
    # An "old" recording: the raw channels only, as the recorder wrote them before viewer channels.
    old, new = tmp_path / "old.mcap", tmp_path / "new.mcap"
    sink = RecordingWriter(old, RecordingReport()).open()
    from protocol.transport import Received

    original = read_recording(path)
    for m in original.messages:
        sink.write(Received(m.key, m.data, m.log_time_ns))
    sink.finish({"operator": {"note": "pool trial 3"}})
    assert not any(t.startswith(VIEWER_TOPIC_PREFIX) for t in read_viewer_topics(old))

    done = subprocess.run([sys.executable, "-m", "recording.cli", "record", "--from-mcap", str(old), str(new)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert f"converted {old} into {new}" in done.stdout
    converted = read_recording(new)
    assert [(m.key, m.data, m.log_time_ns, m.publish_time_ns) for m in converted.messages] == \
           [(m.key, m.data, m.log_time_ns, m.publish_time_ns) for m in original.messages]
    assert converted.metadata["operator"] == {"note": "pool trial 3"}
    assert converted.report.messages == original.report.messages
    topics = read_viewer_topics(new)
    for name in ("scene", "frames", "tracking", "log"):
        assert f"{VIEWER_TOPIC_PREFIX}arm/{arm}/{name}" in topics
    assert topics[f"{VIEWER_TOPIC_PREFIX}arm/{arm}/scene"] == read_viewer_topics(path)[
        f"{VIEWER_TOPIC_PREFIX}arm/{arm}/scene"]

    same = subprocess.run([sys.executable, "-m", "recording.cli", "record", "--from-mcap", str(new), str(new)],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert same.returncode == 1 and "onto itself" in same.stderr


def read_viewer_topics(path: Path) -> dict[str, int]:
    """Message count per topic (every channel)."""
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        for _schema, channel, _message in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


# Pure parts --------------------------------------------------------------------------------------------
def test_json_schema_inlines_references():
    schema = json_schema(ArmState)
    assert schema["title"] == "ArmState" and "INIT" in schema["properties"]["mode"]["enum"]
    batch = json_schema(__import__("protocol").ImuBatch)
    assert batch["properties"]["sensors"]["items"]["properties"]["cal_sys"]["maximum"] == 3


def test_sample_frames_follow_the_pcc_backbone_and_segment_frames():
    geometry = ArmGeometry.paper()
    q = np.array([[0.3, 0.5], [-1.0, 0.4], [2.0, 0.7]])
    frames = geometry.backbone_frames(q, 10)
    np.testing.assert_allclose(frames[:, :3, 3], geometry.backbone(q, 10), atol=1e-12)
    np.testing.assert_allclose(frames[::10], geometry.frames(q), atol=1e-12)


def test_tension_colours_run_from_slack_to_the_maximum():
    assert tension_rgba(0.0)[2] == 1.0  # slack: blue
    low, warn, top = tension_rgba(1.0), tension_rgba(110.0), tension_rgba(500.0)
    assert low[1] > low[0] and warn[0] > 0.9 and warn[1] > 0.7 and top[0] > 0.85 > 0.2 > top[1]


def test_a_state_with_another_arm_size_gets_tracking_but_no_scene():
    viewer = ViewerChannels()
    state = ArmState(mode="ACTIVE", q=[0.0] * 4, tip_xyz_m=[0.0, 0.0, 0.5], tip_d_xyz_m=[0.0, 0.0, 0.5])
    records = viewer.convert("arm/a1/state", state, 1_000)
    assert [r.topic for r in records] == ["foxglove/arm/a1/tracking"]
    assert json.loads(records[0].data)["tip_error_mm"] == 0.0
    assert viewer.convert("arm/a1/cmd/mode", state, 1_000) == []


def test_the_viewer_layout_is_the_generators_and_reads_recorded_topics(lockstep_recording):
    import runpy

    path, arm = lockstep_recording
    generator = runpy.run_path(str(ROOT / "deploy" / "foxglove" / "make_layout.py"))
    layout_file = ROOT / "deploy" / "foxglove" / "arm0-layout.json"
    assert layout_file.read_text() == generator["build"]("arm0").to_json() + "\n", \
        "deploy/foxglove/arm0-layout.json is stale: run python deploy/foxglove/make_layout.py"
    layout = json.loads(generator["build"](arm).to_json())
    used: set[str] = set()

    def walk(node):
        if isinstance(node, dict):
            for name, value in node.items():
                if name in ("topicToRender", "topicPath"):
                    used.add(value)
                elif name == "topics":
                    used.update(value)
                elif name == "value" and isinstance(value, str):
                    used.add(value.split(".")[0])
                else:
                    walk(value)
        elif isinstance(node, list):
            for item in node:
                walk(item)

    walk(layout)
    recorded = read_viewer_topics(path)
    assert used and used <= set(recorded), used - set(recorded)
    panels = json.dumps(layout)
    for panel in ("ThreeDee", "Plot", "Log", "RawMessages"):
        assert f'"panelType": "{panel}"' in panels

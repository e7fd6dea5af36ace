"""A recorded swarm run, read back; the live view of the same run; a replay of it into fresh agents.

One lockstep swarm run of plate_transport (module fixture: sim, five agents, `palanquin record`
via --record, `palanquin view`) is watched by two independent parties the sim waits for: a
Zenoh subscriber of the test's own that keeps every payload it hears, and a Foxglove WebSocket
client (the protocol spoken with `websockets`, no viewer) subscribed to the view's poses.
"""

from __future__ import annotations

import base64
import json
import math
import signal
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from contract import keys
from contract.config.scenario import load_scenario
from contract.messages import Plan, PlateTruth, PoseFrame
from contract.wire import VERSION, Decoder, Envelope
from contract.zenoh_bus import ZenohBus
from palanquin.recording.derive import JSON_SCHEMAS, to_ns
from palanquin.swarm import PALANQUIN, free_port, run_swarm

sys.path.insert(0, str(Path(__file__).parent))
from foxglove_client import receive_sync  # noqa: E402
from protodecode import decode  # noqa: E402

SCENARIO = "plate_transport"  # plate truth, laser scans, the navigator's path and reference
DURATION_S = 2.0  # 10 steps
STEPS = 10
_TICK = threading.Event()


def wait_until(cond, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while not (value := cond()):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        _TICK.wait(0.02)
    return value


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    base = tmp_path_factory.mktemp("recording")
    out = base / "run"
    fleet = load_scenario(SCENARIO).fleet
    listen = f"tcp/127.0.0.1:{free_port()}"
    heard: dict[str, list[bytes]] = defaultdict(list)
    with ZenohBus.open(fleet.network, Decoder.for_fleet(fleet), listen=["tcp/127.0.0.1:0"],
                       connect=[listen]) as counter:
        sub = counter.subscribe(keys.everything(fleet.name), depth=1 << 16)
        counter.declare_token(keys.alive(fleet.name, "tool", "counter"))
        view_err = (base / "view.stderr").open("wb")
        view = subprocess.Popen([*PALANQUIN, "view", "--scenario", SCENARIO, "--connect", listen, "--listen",
                                 "tcp/127.0.0.1:0", "--port", "0"], stdout=subprocess.PIPE, stderr=view_err)
        ws: dict = {}
        stop_ws = threading.Event()
        try:
            line = view.stdout.readline().decode()  # "serving ws://127.0.0.1:PORT" (EOF if it died)
            assert line.startswith("serving ws://"), (line, (base / "view.stderr").read_text())
            url = line.split()[1]
            subscribed = threading.Event()

            def client() -> None:
                try:
                    ws.update(receive_sync(url, ["/palanquin/poses"], STEPS, 180.0, subscribed=subscribed,
                                           stop=stop_ws))
                except BaseException as exc:  # handed to the test
                    ws["error"] = exc

            thread = threading.Thread(target=client, name="ws-client")
            thread.start()
            wait_until(lambda: subscribed.is_set() or "error" in ws, 60.0, "the WebSocket subscription")
            summary = run_swarm(SCENARIO, duration_s=DURATION_S, listen=[listen], out=out, record=True,
                                timeout_s=240.0, handle_signals=False,
                                extra_sim_args=("--wait-for", "tool/counter", "--wait-for", "tool/view"))
            wait_until(lambda: len(ws.get("messages", {}).get("/palanquin/poses", [])) >= STEPS
                       or not thread.is_alive(), 10.0, "the view's poses")
        finally:
            stop_ws.set()
            view.send_signal(signal.SIGINT)
            try:
                view.wait(15.0)
            except subprocess.TimeoutExpired:
                view.kill()
                view.wait()
            view_err.close()
        thread.join(10.0)
        for key, data, _t in sub.take_raw():
            heard[key].append(data)
    return {"out": out, "summary": summary, "heard": dict(heard), "ws": ws, "fleet": fleet,
            "view_rc": view.returncode}


def read_all(path: Path):
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        messages = [(s, c, m) for s, c, m in reader.iter_messages(log_time_order=False)]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return summary, messages, metadata


def raw_only(messages):
    return [(s, c, m) for s, c, m in messages if c.message_encoding.startswith("palanquin-wire")]


def test_every_key_is_recorded_as_often_as_an_independent_subscriber_heard_it(recorded):
    summary, messages, metadata = read_all(recorded["out"] / "run.mcap")
    fleet, heard = recorded["fleet"], recorded["heard"]
    counts = Counter(c.topic for _s, c, _m in raw_only(messages))
    name = fleet.name
    expected = {keys.pose(name), keys.plate(name), keys.path(name), keys.reference(name)}
    for rid in fleet.ids:
        expected |= {keys.plan(name, rid), keys.cmd(name, rid), keys.telemetry(name, rid),
                     keys.laser(name, rid)}
    assert expected <= set(counts), sorted(expected - set(counts))
    assert counts == Counter({k: len(v) for k, v in heard.items()})
    assert counts[keys.pose(name)] == STEPS and all(counts[keys.plan(name, r)] == STEPS for r in fleet.ids)
    # The file is complete (summary, statistics) and says what it holds.
    stats = summary.statistics
    assert stats.message_count == len(messages)
    by_id = Counter(c.id for _s, c, _m in messages)
    assert dict(stats.channel_message_counts) == dict(by_id)
    assert json.loads(metadata["palanquin.recording"]["keys"]) == dict(counts)
    assert metadata["palanquin.fleet"]["fleet"] == name
    assert recorded["summary"]["swarm"]["recording"] == "run.mcap"


def test_every_raw_message_decodes_and_is_what_travelled(recorded):
    _summary, messages, _ = read_all(recorded["out"] / "run.mcap")
    decoder = Decoder.for_fleet(recorded["fleet"])
    per_key: dict[str, list[bytes]] = defaultdict(list)
    for schema, channel, m in raw_only(messages):
        got = decoder.decode(m.data)
        assert isinstance(got, Envelope), (channel.topic, got)
        assert schema.name == f"palanquin.{type(got.msg).__name__}"
        assert channel.message_encoding == schema.encoding == f"palanquin-wire-v{VERSION}"
        assert channel.metadata["palanquin.wire_version"] == str(VERSION)
        assert m.log_time == to_ns(got.send_time_s)  # the publisher's clock, not the recorder's
        schema.data.decode("utf-8")  # text: a WebSocket sink can advertise it
        per_key[channel.topic].append(bytes(m.data))
    for key, sent in recorded["heard"].items():
        assert sorted(per_key[key]) == sorted(sent), key  # byte for byte


def _valid_json(value, schema) -> bool:
    kinds = {"object": dict, "array": list, "string": str, "boolean": bool}
    t = schema.get("type")
    if t == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if t == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if t in kinds and not isinstance(value, kinds[t]):
        return False
    if t == "object":
        props = schema.get("properties", {})
        return all(r in value for r in schema.get("required", [])) and all(
            _valid_json(v, props[k]) for k, v in value.items() if k in props)
    if t == "array":
        return all(_valid_json(v, schema.get("items", {})) for v in value)
    return True


def _walk(msg, visit) -> None:
    """Call visit(field name, value) on every sub-message of a protobuf message."""
    for field, value in msg.ListFields():
        if hasattr(value, "ListFields"):
            items = [value]
        elif isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
            continue
        else:  # a repeated field
            items = list(value)
        for item in items:
            if hasattr(item, "ListFields"):
                visit(field.name, item)
                _walk(item, visit)


def test_derived_channels_are_valid_against_their_schemas_and_agree_with_the_raw_messages(recorded):
    _summary, messages, _ = read_all(recorded["out"] / "run.mcap")
    fleet = recorded["fleet"]
    decoder = Decoder.for_fleet(fleet)
    frames = {}  # capture time [ns] -> PoseFrame
    plans = {}  # (robot id, k) -> Plan
    plates = {}
    for _s, _c, m in raw_only(messages):
        msg = decoder.decode(m.data).msg
        if isinstance(msg, PoseFrame):
            frames[to_ns(msg.capture_time_s)] = msg
        elif isinstance(msg, Plan):
            plans[(fleet.ids[msg.robot], msg.k)] = msg
        elif isinstance(msg, PlateTruth):
            plates[to_ns(msg.time_s)] = msg
    seen = Counter()
    bad_colours, bad_quaternions = [], []

    def visit(name, sub) -> None:
        if sub.DESCRIPTOR.name == "Color" and not sub.a > 0:
            bad_colours.append(name)
        if sub.DESCRIPTOR.name == "Quaternion":
            if abs(math.hypot(sub.x, sub.y, sub.z, sub.w) - 1.0) > 1e-9:
                bad_quaternions.append(name)

    for schema, channel, m in messages:
        if channel.message_encoding == "protobuf":
            msg = decode(schema.name, schema.data, m.data)
            _walk(msg, visit)
            seen[channel.topic] += 1
            if channel.topic == "/palanquin/poses":
                f = frames[m.log_time]
                got = np.array([[p.position.x, p.position.y] for p in msg.poses])
                np.testing.assert_array_equal(got, f.positions[f.seen])
                yaw = np.array([2 * math.atan2(p.orientation.z, p.orientation.w) for p in msg.poses])
                np.testing.assert_allclose(yaw, f.yaw[f.seen], atol=1e-12)
            elif channel.topic == "/palanquin/plans":
                (entity,) = msg.entities
                rid = entity.id.split("/")[1]
                k = int({kv.key: kv.value for kv in entity.metadata}["k"])
                pts = np.array([[p.x, p.y] for p in entity.lines[0].points])
                np.testing.assert_array_equal(pts, plans[(rid, k)].states[:, :2])
            elif channel.topic == "/palanquin/plate":
                p = plates[m.log_time]
                cube = msg.entities[0].cubes[0]
                assert (cube.pose.position.x, cube.pose.position.y) == (p.pose[0], p.pose[1])
        elif channel.message_encoding == "json" and channel.topic != "/palanquin/liveliness":
            name = channel.topic.rsplit("/", 1)[1]
            stored = json.loads(schema.data)
            assert stored == JSON_SCHEMAS[name]
            assert _valid_json(json.loads(m.data), stored), (channel.topic, m.data)
            seen[channel.topic] += 1
    n = fleet.n
    assert seen["/palanquin/poses"] == seen["/palanquin/robots"] == seen["/tf"] == len(frames) == STEPS
    assert seen["/palanquin/plans"] == n * STEPS
    assert seen["/palanquin/plate"] == seen["/palanquin/contacts"] == STEPS
    # With navigation.reference_ahead the navigator also sends Reference(STEPS) after its last command.
    refs = sum(len(v) for k, v in recorded["heard"].items() if keys.parse(k).kind == "reference")
    assert refs == STEPS + int(fleet.navigation.reference_ahead)
    assert seen["/palanquin/reference"] == seen["/palanquin/formation"] == refs
    assert seen["/palanquin/telemetry"] == n * STEPS and seen["/palanquin/path"] >= 1
    assert not bad_colours and not bad_quaternions  # Foxglove's defaults would be invisible


def test_the_live_view_serves_the_poses_of_the_running_swarm(recorded):
    ws = recorded["ws"]
    assert "error" not in ws, ws.get("error")
    assert ws["server"]["op"] == "serverInfo"
    ch = ws["channels"]["/palanquin/poses"]
    assert ch["encoding"] == "protobuf" and ch["schemaName"] == "foxglove.PosesInFrame"
    got = ws["messages"]["/palanquin/poses"]
    assert len(got) == STEPS  # every frame of the run, live
    _summary, messages, _ = read_all(recorded["out"] / "run.mcap")
    decoder = Decoder.for_fleet(recorded["fleet"])
    frames = {to_ns(e.msg.capture_time_s): e.msg for _s, _c, m in raw_only(messages)
              if isinstance(e := decoder.decode(m.data), Envelope) and isinstance(e.msg, PoseFrame)}
    schema = base64.b64decode(ch["schema"])
    for log_time, payload in got:
        msg = decode(ch["schemaName"], schema, payload)
        f = frames[log_time]  # the same frame the recorder wrote, stamped with its capture time
        np.testing.assert_array_equal([[p.position.x, p.position.y] for p in msg.poses], f.positions[f.seen])
    assert recorded["view_rc"] == 0  # SIGINT ends the view cleanly


def test_replay_into_fresh_agents_reproduces_the_recorded_plans(recorded, tmp_path):
    fleet = recorded["fleet"]
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    report = tmp_path / "replay.json"
    logs = []
    replayer = subprocess.Popen(
        [*PALANQUIN, "replay", str(recorded["out"] / "run.mcap"), "--scenario", SCENARIO, "--lockstep",
         "--for-agents", "--listen", endpoint, "--report", str(report)],
        stdout=subprocess.DEVNULL, stderr=(tmp_path / "replay.stderr").open("wb"))
    agents = []
    try:
        for rid in fleet.ids:
            err = (tmp_path / f"agent-{rid}.stderr").open("wb")
            logs.append(err)
            agents.append(subprocess.Popen(
                [*PALANQUIN, "agent", "--scenario", SCENARIO, "--lockstep", "--robot", rid,
                 "--connect", endpoint, "--listen", "tcp/127.0.0.1:0"],
                stdout=subprocess.DEVNULL, stderr=err))
        assert replayer.wait(120.0) == 0, (tmp_path / "replay.stderr").read_text()[-2000:]
        for a in agents:  # the replayed simulator's token went: they leave by themselves
            assert a.wait(30.0) == 0
    finally:
        for p in [replayer, *agents]:
            if p.poll() is None:
                p.kill()
                p.wait()
        for fh in logs:
            fh.close()
    figures = json.loads(report.read_text())
    c = figures["comparison"]
    assert figures["steps"] == STEPS and figures["steps_timed_out"] == 0
    assert c["per_kind"]["plan"]["compared"] == fleet.n * STEPS
    assert c["per_kind"]["cmd"]["compared"] == fleet.n * STEPS
    assert c["missing"] == 0 and c["extra"] == 0
    assert c["max_abs_diff"] <= 1e-9
    # Only what the simulator sent was replayed: the plans compared are the fresh agents' own.
    from_sim = [d for k, v in recorded["heard"].items() for d in v
                if keys.parse(k).kind in ("pose", "plate", "laser", "scan", "mission")]
    assert figures["published"] == len(from_sim)


def test_palanquin_run_records_the_same_messages_as_the_swarm(recorded, tmp_path):
    """`palanquin run --record` (in process, the in-memory hub) writes the same keys and counts,
    and the same plans and commands to 1e-9, as the lockstep swarm's recorder process."""
    from palanquin.recording.replay import Comparison, read_raw
    from palanquin.runner import run

    fleet = recorded["fleet"]
    run(load_scenario(SCENARIO), duration_s=DURATION_S, record=tmp_path / "run.mcap")
    swarm, _ = read_raw(recorded["out"] / "run.mcap", fleet)
    local, tokens = read_raw(tmp_path / "run.mcap", fleet)
    assert Counter(m.key for m in local) == Counter(m.key for m in swarm)
    assert all(m.env is not None for m in local)
    assert keys.alive(fleet.name, "sim", "sim") in tokens
    comparison = Comparison.of(swarm)
    for m in local:
        comparison.add(m.key, m.env.msg)
    report = comparison.report()
    assert report["compared"] == 2 * fleet.n * STEPS and report["missing"] == 0 and report["extra"] == 0
    assert report["max_abs_diff"] <= 1e-9


def test_the_view_plays_a_recording(recorded):
    """`palanquin view RUN.mcap --loop` (its loop, in process): the recording's frames, derived
    anew, over the WebSocket."""
    from palanquin.recording.view import View, view_file

    plate = load_scenario(SCENARIO).plate
    view = View(recorded["fleet"], port=0, plate_size_m=plate.size_m, plate_thickness_m=plate.thickness_m)
    stop = threading.Event()
    player = threading.Thread(target=view_file, args=(recorded["out"] / "run.mcap", view, stop),
                              kwargs={"speed": 20.0, "loop": True})
    player.start()
    try:
        got = receive_sync(f"ws://127.0.0.1:{view.port}", ["/palanquin/poses", "/palanquin/plate"], 5, 60.0)
    finally:
        stop.set()
        player.join(10.0)
        view.close()
    _summary, messages, _ = read_all(recorded["out"] / "run.mcap")
    recorded_poses = {m.log_time: bytes(m.data) for _s, c, m in messages if c.topic == "/palanquin/poses"}
    assert len(got["messages"]["/palanquin/poses"]) == 5 and len(got["messages"]["/palanquin/plate"]) == 5
    for log_time, payload in got["messages"]["/palanquin/poses"]:
        assert payload == recorded_poses[log_time]  # derived anew, byte for byte what the recorder wrote


@pytest.mark.parametrize(("argv", "says"), [
    (["replay", "no-such.mcap", "--scenario", SCENARIO], "no-such.mcap: no such file"),
    (["view", "--scenario", SCENARIO, "--port", "70000"], "--port: must be in 0..65535"),
    (["replay", __file__, "--scenario", SCENARIO], "not a readable MCAP recording"),
])
def test_bad_command_lines_name_what_is_wrong(argv, says, capsys):
    from palanquin.cli import main

    assert main(argv) == 2
    assert says in capsys.readouterr().err


def test_replay_at_recorded_timing_republishes_every_message_byte_for_byte(recorded, tmp_path):
    fleet = recorded["fleet"]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    replayer = subprocess.Popen(
        [*PALANQUIN, "replay", str(recorded["out"] / "run.mcap"), "--scenario", SCENARIO, "--speed", "4",
         "--wait-for", "tool/counter", "--listen", endpoint, "--report", str(tmp_path / "r.json")],
        stdout=subprocess.DEVNULL, stderr=(tmp_path / "replay.stderr").open("wb"))
    heard: dict[str, list[bytes]] = defaultdict(list)
    try:
        with ZenohBus.open(fleet.network, Decoder.for_fleet(fleet), listen=["tcp/127.0.0.1:0"],
                           connect=[endpoint]) as bus:
            sub = bus.subscribe(keys.everything(fleet.name), depth=1 << 16)
            sims = bus.watch_alive(keys.alive(fleet.name, "sim", "*"))
            bus.declare_token(keys.alive(fleet.name, "tool", "counter"))
            assert replayer.wait(120.0) == 0, (tmp_path / "replay.stderr").read_text()[-2000:]
            wait_until(lambda: not sims.alive(), 10.0, "the replayed sim's token to go")
            for key, data, _t in sub.take_raw():
                heard[key].append(data)
            assert sims.alive() == frozenset()
    finally:
        if replayer.poll() is None:
            replayer.kill()
            replayer.wait()
    assert {k: sorted(v) for k, v in heard.items()} == {k: sorted(v) for k, v in recorded["heard"].items()}
    for key, sent in recorded["heard"].items():
        assert heard[key] == sent, key  # in the recorded order, key by key

"""`feelit probe --mock --live`: a client speaking the Foxglove WebSocket protocol (``websockets``,
not the Foxglove SDK the server uses; the SDK 0.30 negotiates it as ``foxglove.sdk.v1``) subscribes while the session runs; what it receives decodes
against the advertised schemas and is, byte for byte, what the session log holds."""
from __future__ import annotations

import json
import struct
import subprocess
import sys
import threading
import time

import pytest

from loopback import free_ur_host

websockets_sync = pytest.importorskip("websockets.sync.client")
pytest.importorskip("foxglove")

WANT = ("/ft/wrench", "/probe/result", "/probe/events")


def _client(url: str, got: dict, done: threading.Event) -> None:
    subs: dict[int, str] = {}
    channels: dict[int, dict] = {}
    with websockets_sync.connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=20) as ws:
        while not done.is_set():
            try:
                msg = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:  # the server went away with the session
                break
            if isinstance(msg, str):
                m = json.loads(msg)
                if m.get("op") == "advertise":
                    new = []
                    for ch in m["channels"]:
                        channels[ch["id"]] = ch
                        if ch["topic"] in WANT:
                            sid = len(subs) + 1
                            subs[sid] = ch["topic"]
                            new.append({"id": sid, "channelId": ch["id"]})
                            got.setdefault("schemas", {})[ch["topic"]] = ch
                    if new:
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            elif msg[0] == 0x01:  # message data: subscription id, log time, payload
                sid, t = struct.unpack_from("<IQ", msg, 1)
                got.setdefault(subs[sid], []).append((t, bytes(msg[13:])))


def test_live_session_sends_the_logs_own_bytes(tmp_path):
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    from logs import open_log

    log = tmp_path / "live.mcap"
    p = subprocess.Popen([sys.executable, "-m", "feelit", "probe", "--mock", "--robot", free_ur_host(), "--at",
                          "0.4,0,0", "--yes", "--log", str(log), "--live", "127.0.0.1:0"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    got: dict = {}
    done = threading.Event()
    t = None
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 120:
            line = p.stdout.readline()
            if line.startswith("live view: ws://"):
                url = line.split()[2]
                t = threading.Thread(target=_client, args=(url, got, done), daemon=True)
                t.start()
                break
            if not line and p.poll() is not None:
                break
        assert t is not None, p.stderr.read()[-3000:]
        out, err = p.communicate(timeout=240)
    finally:
        done.set()
        if p.poll() is None:
            p.kill()
        if t is not None:
            t.join(10)
    assert p.returncode == 0, out[-2000:] + err[-3000:]
    for topic in WANT:
        assert got.get(topic), f"nothing received on {topic}: {sorted(got)}"
    # the throttle: at most THROTTLE_HZ of the 1 kHz stream reaches a viewer (the log keeps all of it)
    from feelit.live import THROTTLE_HZ

    ft_hz = dict(THROTTLE_HZ)["/ft/"]
    times = [t for t, _ in got["/ft/wrench"]]
    assert min(b - a for a, b in zip(times, times[1:])) >= int(1e9 / ft_hz) - 1
    factory = DecoderFactory()
    with open_log(log) as r:
        logged = {topic: {(m.log_time_ns, m.msg) for m in r.messages(topic, raw=True)} for topic in WANT}
        n_ft = len(logged["/ft/wrench"])
    assert len(got["/ft/wrench"]) < n_ft / 5
    for i, topic in enumerate(WANT):
        ch = got["schemas"][topic]
        assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg"
        dec = factory.decoder_for("cdr", Schema(id=i + 1, name=ch["schemaName"], encoding="ros2msg",
                                                data=ch["schema"].encode()))
        for t_ns, data in got[topic]:
            assert (t_ns, data) in logged[topic], topic  # the very bytes the log wrote, at its log time
            dec(data)  # and they decode against the advertised definition
    result = DecoderFactory().decoder_for("cdr", Schema(id=9, name="feelit_msgs/msg/ProbeResult", encoding="ros2msg",
                                                        data=got["schemas"]["/probe/result"]["schema"].encode()))
    (res,) = [result(d) for _, d in got["/probe/result"]]
    assert res.accepted and 0.3 < res.measurement_value < 0.7  # the mock surface's static mu is 0.5


def test_the_shipped_layout_is_the_generated_one_and_names_real_fields():
    """docs/foxglove/feelit.json is what feelit.live_layout builds (regenerate: python -m
    feelit.live_layout), and every message path in it is a field of the logged definitions."""
    import json
    from pathlib import Path

    from feelit.live_layout import LAYOUT_TOPICS, layout_json
    from logs import schema
    from probe import record

    shipped = (Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "feelit.json").read_text()
    assert json.loads(shipped) == json.loads(layout_json())
    known = {record.FRICTION_TOPIC: "feelit_msgs/msg/FrictionSample", record.EVENTS_TOPIC: "feelit_msgs/msg/ProbeEvent",
             "/ft/wrench": "geometry_msgs/msg/WrenchStamped"}
    paths = [p["value"] for item in _panels(json.loads(shipped)) for p in item.get("config", {}).get("paths", [])]
    assert paths
    for path in paths:
        topic, _, fields = path.partition(".")
        assert topic in LAYOUT_TOPICS
        t = known[topic]
        for name in fields.split("."):
            spec = {n: base for base, _arr, n in schema.fields(t)}
            assert name in spec, (path, name)
            t = spec[name]


def _panels(node):
    if node.get("type") == "panel":
        yield node
    for it in node.get("items", []):
        yield from _panels(it["content"])
    if "content" in node and isinstance(node["content"], dict):
        yield from _panels(node["content"])


def test_the_live_view_uses_the_figures_property_range():
    from estimator import MaterialTable
    from estimator.map.export import property_range
    from feelit.live_layout import MU_RANGE

    assert MU_RANGE == tuple(round(v, 3) for v in property_range(MaterialTable.friction_rubber()))

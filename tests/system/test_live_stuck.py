"""A viewer that connects, subscribes and then never reads must not hold the session up: the
publishing call (the tap, on the log's writer thread) returns at once whatever the client does,
the server drops the client's backlog (oldest first) instead of waiting, the log keeps every
record, and closing the view does not wait for the client either.

These test the mechanism, not real-time margins: the client is stuck for the whole publishing
phase, so a publishing call that waited for it would never return (the calls run on a thread
that the test joins with a timeout, so such a bug fails the test instead of hanging it)."""
from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import pytest

websockets_sync = pytest.importorskip("websockets.sync.client")
pytest.importorskip("foxglove")

from feelit.live import BACKLOG, STOP_TIMEOUT_S, LiveConfig, LiveView  # noqa: E402

TOPIC, ROS_TYPE = "/camera/color", "sensor_msgs/msg/Image"
#: the stuck client's receive buffer (bytes; Linux doubles the request): set, so that it does not grow to
#: tcp_rmem max (32 MiB here) and the server's backlog overflows soon; not tiny, so that the drain is fast
RCVBUF = 256 << 10
#: every call must return within this (s): generous against scheduling on a loaded host (a call
#: takes microseconds); a call that waited for this client would wait for ever
CALL_BOUND_S = 2.0


def _tcp_wmem_max() -> int:
    """The most a TCP socket's send buffer grows to (bytes), from /proc (4 MiB default)."""
    try:
        return int(Path("/proc/sys/net/ipv4/tcp_wmem").read_text().split()[2])
    except (OSError, IndexError, ValueError):
        return 4 << 20


class StuckClient:
    """A Foxglove WebSocket client (``websockets``) that subscribes to ``topic`` and then does not
    read: ``max_queue=1`` stops its reader once one frame waits, the receive buffer fills, then
    the server's send buffer. :meth:`drain` reads at last."""

    def __init__(self, view: LiveView, topic: str) -> None:
        sock = socket.create_connection(("127.0.0.1", view.port), timeout=20)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
        self.ws = websockets_sync.connect(view.url, sock=sock, subprotocols=["foxglove.sdk.v1"], open_timeout=20,
                                          ping_interval=None, max_queue=1)
        while True:
            m = json.loads(self.ws.recv(timeout=20))
            if m.get("op") == "advertise":
                (ch,) = [c for c in m["channels"] if c["topic"] == topic]
                break
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": ch["id"]}]}))
        self.payloads: list[bytes] = []
        t0 = time.monotonic()
        while not view.subscribed(topic):
            assert time.monotonic() - t0 < 20, "the subscription did not reach the server"
            time.sleep(0.01)

    def drain(self) -> list[int]:
        """Read everything left; the sequence numbers (first 8 bytes of each payload) received."""
        from websockets.exceptions import ConnectionClosed

        got = []
        try:
            while True:
                msg = self.ws.recv(timeout=2.0)
                if isinstance(msg, bytes) and msg[0] == 0x01:  # opcode, subscription id, log time, payload
                    got.append(int.from_bytes(msg[13:21], "little"))
                    self.payloads.append(bytes(msg[13:]))
        except (TimeoutError, ConnectionClosed):
            pass
        self.ws.close()
        return got

    def abort(self) -> None:
        """Drop the connection without reading (the server's pending stop then ends)."""
        self.ws.socket.close()


def _publish(view: LiveView, n: int, size: int) -> list[float]:
    """``n`` messages of ``size`` bytes through the tap on a thread of their own (as the log's writer
    thread calls it); each call's duration (s). Fails, rather than hangs, if a call blocks."""
    durations: list[float] = []

    def run() -> None:
        for i in range(n):
            t = time.perf_counter()
            view.tap(TOPIC, ROS_TYPE, i.to_bytes(8, "little") + bytes(size - 8), (i + 1) * 1_000_000)
            durations.append(time.perf_counter() - t)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    th.join(60)
    assert not th.is_alive(), f"publishing blocked: {len(durations)} of {n} calls returned"
    return durations


def test_a_client_that_never_reads_does_not_block_the_tap_and_loses_its_oldest_messages():
    view = LiveView(LiveConfig(port=0))
    view.advertise({TOPIC: ROS_TYPE})
    client = StuckClient(view, TOPIC)
    n, size = 6000, 2000  # 12 MB: far more than the backlog and the socket buffers together hold
    try:
        durations = _publish(view, n, size)
        assert max(durations) < CALL_BOUND_S
        got = client.drain()
    finally:
        stopped = view.close(linger_s=0.0)
    assert stopped  # it read at last, so it took its close frame
    # the server dropped what the client could not take, oldest first: what reached it is at most the
    # backlog plus what the two sockets buffered (the server's send buffer grows to tcp_wmem max, the
    # client's receive buffer is RCVBUF), plus the frame waiting in websockets' queue
    in_sockets = (_tcp_wmem_max() + 2 * RCVBUF) // size + 2
    assert 0 < len(got) <= BACKLOG + in_sockets < n
    assert got == sorted(got) and got[-1] == n - 1  # in order, and the newest message was kept


def test_closing_the_view_does_not_wait_for_a_client_that_never_reads():
    """The SDK's own stop() waits for every client to take its close frame, for ever for this one."""
    view = LiveView(LiveConfig(port=0))
    view.advertise({TOPIC: ROS_TYPE})
    client = StuckClient(view, TOPIC)
    try:
        _publish(view, 4000, 2000)  # 8 MB: the sockets are full
        result: list[bool] = []
        closer = threading.Thread(target=lambda: result.append(view.close(linger_s=0.0)), daemon=True)
        closer.start()
        closer.join(STOP_TIMEOUT_S + CALL_BOUND_S)
        assert len(result) == 1, "close() waited for the stuck client"  # the promise: it returns in time
        # usually False (the server could not hand this client its close frame); once in three full-suite
        # runs it was True, the server stopping in time; why was not found (a guess: the SDK dropping
        # the overflowing client), so the test holds the promise only, not which way it was kept
        assert view.close() is result[0]  # idempotent: no second stop, no second wait
    finally:
        client.abort()


def test_the_log_keeps_every_record_while_a_viewer_is_stuck(tmp_path):
    """The whole path, SessionLog -> tap -> server -> stuck client: the log writes everything (no drop,
    the writer thread never waits for the viewer) and closes."""
    from drivers.types import WrenchSample
    from logs import SessionLog, open_log
    from logs import messages as M

    view = LiveView(LiveConfig(port=0))
    view.advertise({TOPIC: ROS_TYPE, "/ft/wrench": "geometry_msgs/msg/WrenchStamped"})
    client = StuckClient(view, TOPIC)
    import numpy as np

    img = np.zeros((100, 100, 3), np.uint8)  # 30 kB per frame
    n_ft, n_img = 20_000, 2000  # 60 MB of images: more than the client's backlog and sockets hold
    try:
        slog = SessionLog(tmp_path / "stuck.mcap")
        slog.add_tap(view.tap)
        t0 = 10**9
        n_written = 0
        for i in range(n_ft):
            slog.log_wrench(WrenchSample(t0 + i * 1_000_000, i, (0.0, 0.0, 10.0), (0.0, 0.0, 0.0)))
            if i % (n_ft // n_img) == 0:
                slog.write(TOPIC, M.Image.from_array(t0 + i * 1_000_000, "camera_color_optical_frame", img, "rgb8"),
                           t0 + i * 1_000_000)
                n_written += 1
        closer = threading.Thread(target=slog.close, daemon=True)
        closer.start()
        closer.join(60)
        assert not closer.is_alive(), "the log did not close: its writer thread waits for the viewer"
        st = slog.stats()
        assert st.dropped == 0
        assert st.messages_by_topic["/ft/wrench"] == n_ft and st.messages_by_topic[TOPIC] == n_written
        with open_log(tmp_path / "stuck.mcap") as r:
            assert sum(1 for _ in r.messages(TOPIC, raw=True)) == n_written
        got = client.drain()
        # the viewer got some, the server dropped the rest (bounds as in the test above)
        assert 0 < len(got) <= BACKLOG + (_tcp_wmem_max() + 2 * RCVBUF) // img.nbytes + 2 < n_written
    finally:
        view.close(linger_s=0.0)


def test_a_viewer_that_subscribes_late_gets_the_static_transforms(tmp_path):
    """/tf_static is written once, when recording starts; a viewer that connects later still gets it
    (re-sent on its subscription, with the next record the view is handed), once, the log's own bytes."""
    from drivers.types import WrenchSample
    from logs import SessionLog
    from logs import messages as M

    view = LiveView(LiveConfig(port=0))
    written: list[tuple[str, bytes]] = []

    def tap(topic: str, ros_type: str, data: bytes, t: int) -> None:
        written.append((topic, data))
        view.tap(topic, ros_type, data, t)

    try:
        slog = SessionLog(tmp_path / "tf.mcap")
        slog.add_tap(tap)
        tf = M.TFMessage((M.TransformStamped(10**9, "base", "map", (0.1, 0.2, 0.3), (0.0, 0.0, 0.0, 1.0)),))
        slog.write("/tf_static", tf, 10**9)
        assert slog.flush()
        client = StuckClient(view, "/tf_static")  # subscribes after the message went out
        slog.log_wrench(WrenchSample(3 * 10**9, 0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0)))  # the next record
        slog.close()
        client.drain()
    finally:
        view.close(linger_s=0.0)
    static = [d for topic, d in written if topic == "/tf_static"]
    assert len(static) == 1 and client.payloads == static

"""The live view: the session streamed to Foxglove while it runs (``feelit probe --live``).

A Foxglove WebSocket server (the Foxglove SDK, ``foxglove-sdk`` 0.30: the Foxglove WebSocket
protocol, negotiated as subprotocol ``foxglove.sdk.v1``; Foxglove connects to it with "Open
connection > Foxglove WebSocket") is fed from the
session log's writer thread: every record the log writes is handed, as the same CDR bytes, to
:meth:`LiveView.tap` (write once, send twice: no second encoding). Channels carry the log's
schemas (``ros2msg``, the full rosbag2-style definition) and topics, so a viewer decodes them
exactly as it decodes the MCAP file.

What is sent at which rate (the log always keeps every sample):

==========================  =====================================================
topics                      sent to viewers
==========================  =====================================================
``/ft/*`` (1 kHz)           at most 50 Hz (every sample after 20 ms has passed)
``/tf`` (50 Hz)             at most 30 Hz
``/arm/*`` (500 Hz)         at most 20 Hz
everything else             every message (events, results, beliefs, map clouds,
                            camera frames)
==========================  =====================================================

The control loop never waits for a viewer: the tap runs on the log's writer thread, does
nothing for a channel nobody subscribed to, and the SDK queues each client's messages in a
bounded backlog (:data:`BACKLOG` messages) and drops the oldest when a slow or stuck client
cannot take them; the publishing call returns in microseconds whatever the client does
(tests/system/test_live_stuck.py, bench/bench_live.py). Closing the view does not wait for such
a client either (the SDK's own ``stop()`` would, for ever: see :meth:`LiveView.close`). The
server binds to loopback unless told otherwise (a non-loopback address must be asked for
explicitly).
"""
from __future__ import annotations

import ipaddress
import logging
import threading
from dataclasses import dataclass
from typing import Any

__all__ = ["LiveView", "LiveConfig", "parse_live_address", "THROTTLE_HZ", "SESSION_TOPICS", "STOP_TIMEOUT_S",
           "LATCHED"]

log = logging.getLogger(__name__)

#: topic prefix -> the most messages per second a viewer gets (first match wins). The cost is per message
#: sent (about 80 us of CPU each: 2.7 % of a core at 303 messages/s, 1.5 % at 148, bench/bench_live.py on
#: a quiet machine; 20-26 us of it in the publishing call, the rest in the SDK's server thread), so the
#: rates are what a person watching needs: a force plot at 50 Hz is a smooth line, the 3D panel follows
#: the arm at 30 Hz, the arm's other topics are read as numbers
THROTTLE_HZ: tuple[tuple[str, float], ...] = (("/ft/", 50.0), ("/arm/", 20.0), ("/tf", 30.0))
#: messages per client the server keeps before it drops the oldest (a slow or stuck viewer)
BACKLOG = 1024
#: how long :meth:`LiveView.close` waits for the server to stop (s): a client that reads takes its close
#: frame within milliseconds on loopback, one across a network within a round trip or two
STOP_TIMEOUT_S = 2.0
#: topics whose latest message a viewer that subscribes late gets at once (re-sent on a subscription): the
#: log's latched ``/tf_static`` (written once, at the start: without it a late viewer cannot place the map or
#: the sensor) and the camera images (taken in bursts, while mapping; a viewer shows the latest one anyway)
LATCHED: frozenset[str] = frozenset({"/tf_static", "/camera/color", "/camera/labels_color"})
#: the probing session's topics, advertised when the view starts (others appear with their first message)
SESSION_TOPICS: dict[str, str] = {
    "/probe/events": "feelit_msgs/msg/ProbeEvent", "/probe/result": "feelit_msgs/msg/ProbeResult",
    "/probe/friction": "feelit_msgs/msg/FrictionSample", "/estimator/belief": "feelit_msgs/msg/RegionBelief",
    "/map/touched_voxels": "sensor_msgs/msg/PointCloud2", "/map/touch": "feelit_msgs/msg/MapTouch",
    "/ft/wrench": "geometry_msgs/msg/WrenchStamped", "/tf": "tf2_msgs/msg/TFMessage",
}


def parse_live_address(text: str | None, allow_remote: bool = False) -> tuple[str, int]:
    """``HOST:PORT``, ``:PORT`` or ``HOST`` (port 8765, Foxglove's default) -> (host, port).
    A non-loopback host needs ``allow_remote`` (ValueError otherwise)."""
    host, port = "127.0.0.1", 8765
    if text:
        h, sep, p = text.rpartition(":")
        if sep:
            host = h or host
            try:
                port = int(p)
            except ValueError:
                raise ValueError(f"--live {text!r}: the port must be a number") from None
        else:
            host = text
    if not 0 <= port <= 65535:
        raise ValueError(f"--live {text!r}: port {port} out of range")
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host == "localhost"
    if not loopback and not allow_remote:
        raise ValueError(f"--live {text!r}: {host} is not a loopback address; pass --live-remote to serve the "
                         f"session to other machines")
    return host, port


@dataclass
class LiveConfig:
    host: str = "127.0.0.1"
    port: int = 8765  #: 0: any free port (see :attr:`LiveView.port`)
    throttle_hz: tuple[tuple[str, float], ...] = THROTTLE_HZ


@dataclass
class _Topic:
    channel: Any
    min_gap_ns: int
    last_ns: int = -(1 << 62)
    sent: int = 0
    skipped: int = 0
    #: the latest message (bytes, log time) of a :data:`LATCHED` topic
    latest: tuple[bytes, int] | None = None


def _listener() -> Any:
    """The SDK's server listener (its ``ServerListener``, whose other callbacks do nothing): notes
    subscriptions to latched topics in ``pending``, on the server's thread; the re-send happens on
    the tap's thread (:meth:`LiveView.tap`)."""
    from foxglove.websocket import ServerListener

    class _Listener(ServerListener):
        def __init__(self) -> None:
            self.pending: set[str] = set()

        def on_subscribe(self, client: Any, channel: Any) -> None:
            if channel.topic in LATCHED:
                self.pending.add(channel.topic)

    return _Listener()


class LiveView:
    """A Foxglove WebSocket server fed by a session log (``log.add_tap(view.tap)``)."""

    def __init__(self, config: LiveConfig | None = None) -> None:
        import foxglove

        from logs import schema

        self.config = config or LiveConfig()
        self._fg = foxglove
        self._schema = schema
        self._ctx = foxglove.Context()
        self._listener = _listener()
        self._server = foxglove.start_server(name="feelit", host=self.config.host, port=self.config.port,
                                             context=self._ctx, message_backlog_size=BACKLOG,
                                             server_listener=self._listener)
        #: read once: the server object is busy (and refuses reads) while a stop waits for a client
        self._port = int(self._server.port)
        self._topics: dict[str, _Topic] = {}
        self._lock = threading.Lock()
        self._stopping: threading.Thread | None = None
        log.info("live view on ws://%s:%d", self.config.host, self.port)

    @property
    def port(self) -> int:
        return self._port

    @property
    def url(self) -> str:
        return f"ws://{self.config.host}:{self.port}"

    def _topic(self, topic: str, ros_type: str) -> _Topic:
        t = self._topics.get(topic)
        if t is None:
            with self._lock:
                t = self._topics.get(topic)
                if t is None:
                    definition = self._schema.full_definition(ros_type).encode()
                    ch = self._fg.Channel(topic, schema=self._fg.Schema(name=ros_type, encoding="ros2msg",
                                                                        data=definition),
                                          message_encoding="cdr", context=self._ctx)
                    hz = next((r for p, r in self.config.throttle_hz if topic.startswith(p)), 0.0)
                    t = _Topic(ch, int(1e9 / hz) if hz > 0 else 0)
                    self._topics[topic] = t
        return t

    def tap(self, topic: str, ros_type: str, data: bytes, log_time_ns: int) -> None:
        """One record the log wrote: send its bytes to the viewers subscribed to ``topic``."""
        if self._listener.pending:
            self._resend_latched()
        t = self._topic(topic, ros_type)
        if topic in LATCHED:
            t.latest = (data, log_time_ns)
        if t.min_gap_ns and log_time_ns - t.last_ns < t.min_gap_ns:  # first: no call into the SDK
            t.skipped += 1
            return
        if not t.channel.has_sinks():
            return
        t.last_ns = log_time_ns
        t.sent += 1
        t.channel.log(data, log_time=log_time_ns)

    def _resend_latched(self) -> None:
        """Send the latest message of each latched topic a viewer subscribed to since the last call (to
        every subscriber of that topic: a repeated static transform or image is harmless)."""
        pending = self._listener.pending
        for topic in list(pending):
            pending.discard(topic)
            t = self._topics.get(topic)
            if t is not None and t.latest is not None:
                t.channel.log(t.latest[0], log_time=t.latest[1])

    def advertise(self, topics: dict[str, str]) -> None:
        """Create the channels of ``topics`` (topic -> ROS type) now, before their first message, so a
        viewer can subscribe to a topic that is written once (a probe result) before it is written."""
        for topic, ros_type in topics.items():
            self._topic(topic, ros_type)

    def subscribed(self, topic: str) -> bool:
        """Whether a viewer is subscribed to ``topic`` now (False for a topic not advertised yet)."""
        t = self._topics.get(topic)
        return t is not None and bool(t.channel.has_sinks())

    def stats(self) -> dict[str, tuple[int, int]]:
        """topic -> (messages sent to viewers, messages skipped by the throttle)."""
        return {k: (v.sent, v.skipped) for k, v in self._topics.items()}

    def close(self, linger_s: float = 0.5, stop_timeout_s: float = STOP_TIMEOUT_S) -> bool:
        """Stop the server, after ``linger_s`` for the last messages to reach the viewers.

        The SDK's ``stop()`` waits for every client to take its close frame, which a client that
        stopped reading (its socket buffers full) never does: it would hold the session's exit
        forever. So ``stop()`` runs on a daemon thread and is waited for at most
        ``stop_timeout_s``; then the server is abandoned (logged; it ends with the process).
        Returns whether the server stopped in time. Idempotent."""
        import time

        if self._stopping is not None:
            return not self._stopping.is_alive()
        time.sleep(linger_s)
        self._stopping = threading.Thread(target=self._server.stop, name="LiveView.stop", daemon=True)
        self._stopping.start()
        self._stopping.join(stop_timeout_s)
        if self._stopping.is_alive():
            log.warning("live view %s: a viewer does not read (its socket is full); the server is left to "
                        "end with the process", self.url)
            return False
        return True

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

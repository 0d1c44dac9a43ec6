"""A mock Robotous RFT force-torque sensor speaking the RFT CAN protocol.

The mock keeps its own protocol constants (not :mod:`drivers.rft_can`'s, so that a wrong
driver constant fails the driver tests instead of being mirrored here), from:

* Robotous, *RFT Series 6-Axis Force Torque Sensor, Installation and Operation Manual*
  rev. 1.8: §3.2 command data field 8 bytes, response data field 16 bytes; §3.3 "Start
  F/T Data Output" is command 11 (0x0B), "Stop" 12 (0x0C), "Set Bias" 17 (0x11), only stop
  and bias are executable while measuring, the sensor idles after power-up; §3.4 CAN 2.0
  standard identifiers at 1 Mbit/s, receiver id 100 (0x64), transmitter ids 1 and 2, filter
  off, 200 Hz output.
* Robotous's SDK header ``RFT_IF_PACKET_Rev1.2.h``: command ids 1..18, output-rate codes
  (0 = the 200 Hz default, 1..8 = 10, 20, 50, 100, 200, 333 (a 3 ms period; the header
  names it 300), 500, 1000 Hz), filter types (0 none, 1 first-order low-pass) and cutoff
  codes 1..14, two CAN frames per 16-byte response; Robotous's sample code: force =
  raw / 50 N, torque = raw / 2000 Nm ("for more information refer to the RFT sensor
  manual"; the manual's per-model divider table was not available), the F/T response
  layout [command, six big-endian int16, overload bits Fx 0x20 .. Tz 0x01].

No worked example packet of the manual could be found; the tests build the expected packets
byte by byte from these layouts.

Two transports, so the real driver runs unchanged against it:

* :class:`VirtualCanTransport` -- python-can's in-process ``virtual`` bus;
* :class:`SlcanPtyTransport` -- a mock SLCAN (Lawicel ASCII) USB-CAN adapter on a
  pseudo-terminal; the driver opens it with python-can's own ``slcan`` interface
  (``can.Bus(interface="slcan", channel=port.path, bitrate=1_000_000, sleep_after_open=0)``).
  It checks commands as a Lawicel CANUSB does (see the class docstring).

``source()`` returns the six wrench values (N, Nm, sensor frame) the sensor measures now;
``clock`` (``drivers.clock.Clock``, e.g. a ``ScaledClock``) sets the stream period.
"""
from __future__ import annotations

import logging
import queue
import struct
import threading
import time
from typing import Callable, NamedTuple, Sequence

import can

from drivers.clock import Clock

from ._stream import StreamingSensorMock
from .faults import Faults
from .pty import PtyPort

__all__ = ["RFTDevice", "VirtualCanTransport", "SlcanPtyTransport", "MockRFT", "RxFrame", "virtual_rft", "pipe_rft",
           "slcan_rft", "RFT_RX_ID", "RFT_TX_IDS", "RFT_FORCE_DIVIDER", "RFT_TORQUE_DIVIDER"]

log = logging.getLogger(__name__)
Frame = tuple[int, bytes]

# ---------------------------------------------------------------- constants (manual §3.3-3.4, SDK header)
RFT_RX_ID = 0x64
RFT_TX_IDS = (0x01, 0x02)
RFT_FORCE_DIVIDER = 50.0  # counts per N
RFT_TORQUE_DIVIDER = 2000.0  # counts per Nm
_CMD_READ_MODEL = 1
_CMD_READ_SERIAL = 2
_CMD_READ_FIRMWARE = 3
_CMD_SET_FILTER = 8
_CMD_READ_FILTER = 9
_CMD_FT_ONCE = 10
_CMD_FT_START = 11
_CMD_FT_STOP = 12
_CMD_SET_RATE = 15
_CMD_READ_RATE = 16
_CMD_SET_BIAS = 17
_CMD_READ_OVERLOAD_COUNT = 18
#: output-rate code -> Hz (code 0: the 200 Hz default)
_RATE_OF_CODE = {0: 200, 1: 10, 2: 20, 3: 50, 4: 100, 5: 200, 6: 333, 7: 500, 8: 1000}
_CODE_OF_RATE = {hz: c for c, hz in _RATE_OF_CODE.items() if c}
_CUTOFF_CODES = range(1, 15)
#: overload bits of Fx Fy Fz Tx Ty Tz
_OVERLOAD_BITS = (0x20, 0x10, 0x08, 0x04, 0x02, 0x01)
#: set-command error codes
_ERR_UNSUPPORTED = 1
_ERR_RANGE = 2


class RxFrame(NamedTuple):
    """A CAN frame a transport received for the sensor."""

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_remote_frame: bool = False


def ft_field(wrench: Sequence[float], overload_bits: int = 0, force_divider: float = RFT_FORCE_DIVIDER,
             torque_divider: float = RFT_TORQUE_DIVIDER, command: int = _CMD_FT_START) -> bytes:
    """The 16-byte F/T response field: command, six big-endian int16 counts (rounded,
    clipped), the overload bits, two zero bytes."""
    raw = [round(w * (force_divider if i < 3 else torque_divider)) for i, w in enumerate(wrench)]
    return bytes([command]) + struct.pack(">6h", *(max(-32768, min(32767, r)) for r in raw)) + \
        bytes([overload_bits & 0xFF, 0, 0])


class RFTDevice:
    """The sensor's protocol logic, independent of the transport."""

    def __init__(self, source: Callable[[], Sequence[float]], *, model: str = "RFT80-6A01",
                 serial: str = "MOCK0001", firmware: str = "V1.0 mock", rx_id: int = RFT_RX_ID,
                 tx_ids: tuple[int, int] = RFT_TX_IDS, force_divider: float = RFT_FORCE_DIVIDER,
                 torque_divider: float = RFT_TORQUE_DIVIDER, overload_force_n: float = 300.0,
                 overload_torque_nm: float = 10.0, rate_hz: int = 200) -> None:
        self.source = source
        self.model, self.serial, self.firmware = model, serial, firmware
        self.rx_id, self.tx_ids = rx_id, tx_ids
        self.fdiv, self.tdiv = force_divider, torque_divider
        self.overload_force_n, self.overload_torque_nm = overload_force_n, overload_torque_nm
        self.rate_hz = rate_hz
        self.filter = (0, 0)
        self.streaming = False
        self.bias: tuple[float, ...] = (0.0,) * 6
        self.commands: list[int] = []  #: every command code received, in order

    def _reply(self, field: bytes) -> list[Frame]:
        field = field.ljust(16, b"\x00")
        return [(self.tx_ids[0], field[:8]), (self.tx_ids[1], field[8:16])]

    @staticmethod
    def _text(code: int, s: str) -> bytes:
        return bytes([code]) + s.encode("ascii")[:15].ljust(15, b"\x00")

    def measure(self) -> tuple[Sequence[float], int]:
        """The biased wrench now and its overload bits."""
        w = [float(v) - b for v, b in zip(self.source(), self.bias)]
        bits = 0
        for i, (bit, lim) in enumerate(zip(_OVERLOAD_BITS,
                                          (self.overload_force_n,) * 3 + (self.overload_torque_nm,) * 3)):
            if abs(w[i]) > lim:
                bits |= bit
        return w, bits

    def ft_frames(self, command: int = _CMD_FT_START) -> tuple[list[Frame], Sequence[float]]:
        w, bits = self.measure()
        return self._reply(ft_field(w, bits, self.fdiv, self.tdiv, command)), w

    def handle(self, data: bytes) -> list[Frame]:
        """Process one command data field; return the reply frames (maybe none)."""
        if not data:
            return []
        code = data[0]
        self.commands.append(code)
        arg = lambda i: data[i] if len(data) > i else 0  # noqa: E731
        ok = lambda err=0: self._reply(bytes([code, 0 if err else 1, err]))  # noqa: E731
        if code == _CMD_FT_STOP:
            self.streaming = False
            return []
        if code == _CMD_SET_BIAS:
            if arg(1):
                self.bias = tuple(float(v) for v in self.source())
            else:
                self.bias = (0.0,) * 6
            return []
        if code == _CMD_FT_START:
            self.streaming = True
            return []
        if self.streaming:  # manual §3.3: only stop and bias are accepted while measuring
            return []
        if code == _CMD_READ_MODEL:
            return self._reply(self._text(code, self.model))
        if code == _CMD_READ_SERIAL:
            return self._reply(self._text(code, self.serial))
        if code == _CMD_READ_FIRMWARE:
            return self._reply(self._text(code, self.firmware))
        if code == _CMD_SET_RATE:
            if arg(1) not in _RATE_OF_CODE:
                return ok(_ERR_RANGE)
            self.rate_hz = _RATE_OF_CODE[arg(1)]
            return ok()
        if code == _CMD_READ_RATE:
            return self._reply(bytes([code, _CODE_OF_RATE.get(self.rate_hz, 0)]))
        if code == _CMD_SET_FILTER:
            if arg(1) not in (0, 1) or (arg(1) == 1 and arg(2) not in _CUTOFF_CODES):
                return ok(_ERR_RANGE)
            self.filter = (arg(1), arg(2))
            return ok()
        if code == _CMD_READ_FILTER:
            return self._reply(bytes([code, *self.filter]))
        if code == _CMD_FT_ONCE:
            return self.ft_frames(_CMD_FT_ONCE)[0]
        if code == _CMD_READ_OVERLOAD_COUNT:
            return self._reply(bytes([code, 0, 0, 0, 0, 0, 0]))
        return ok(_ERR_UNSUPPORTED)


class VirtualCanTransport:
    """python-can ``virtual`` bus (in-process), or any python-can bus handed in as ``bus``."""

    def __init__(self, channel: str, bus: can.BusABC | None = None) -> None:
        self.channel = channel
        self.bus = bus if bus is not None else can.Bus(interface="virtual", channel=channel,
                                                       receive_own_messages=False)
        self.closed = False

    def send(self, frames: Sequence[Frame], faults: Faults, stamp_s: float | None = None) -> None:
        """``stamp_s``: the wall-clock time the frames were due (a bus that keeps message stamps,
        :class:`mock_hw.canpipe.PipeBus`, carries it; python-can's ``virtual`` bus stamps its own)."""
        ts = stamp_s or 0.0
        for _ in range(faults.take_garbage()):
            data = faults.random_bytes(8)
            self.bus.send(can.Message(timestamp=ts, arbitration_id=frames[0][0] if frames else 1, data=data,
                                      is_extended_id=False))
        out = []
        for fid, data in frames:
            if faults.take_drop():
                continue
            if faults.take_corrupt():
                data = data[:5]  # a truncated frame: detectable by length
            out.append(can.Message(timestamp=ts, arbitration_id=fid, data=data, is_extended_id=False))
        send_many = getattr(self.bus, "send_many", None)
        if send_many is not None:
            send_many(out)  # one write for the sample's frames (mock_hw.canpipe.PipeBus)
        else:
            for m in out:
                self.bus.send(m)

    def recv(self, timeout_s: float) -> list[RxFrame]:
        msg = self.bus.recv(timeout_s)
        out = []
        while msg is not None:
            out.append(RxFrame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_remote_frame))
            msg = self.bus.recv(0)
        return out

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.bus.shutdown()


_HEX = frozenset("0123456789ABCDEFabcdef")
_OK = b"\r"
_BELL = b"\a"
#: the longest valid command, "T" + 8 id digits + length + 16 data digits, is 26 characters;
#: a line longer than this buffer is refused (the Lawicel document gives no buffer size)
_MAX_LINE = 32
#: status-flag bit the mock sets after it lost frames to a full pty ("data overrun")
_FLAG_DATA_OVERRUN = 0x08


def _hex(text: str, digits: int) -> int | None:
    if len(text) != digits or not set(text) <= _HEX:
        return None
    return int(text, 16)


class SlcanPtyTransport:
    """A mock SLCAN (Lawicel CANUSB) USB-CAN adapter on a pseudo-terminal.

    Commands as the LAWICEL CANUSB/CAN232 ASCII protocol gives them (the Lawicel command
    list as reproduced by CANUSB-compatible adapters' manuals, e.g. EasySync USB2-F-7x01
    §4.1, esd CAN-USB-Micro appendix, Titan USB-2CAN-M §8.3): every command ends with CR;
    success is CR (``z``/``Z`` CR after a transmitted standard/extended frame), failure is
    BELL (0x07). Checked here as there:

    * ``Sn`` (n 0..8) and ``sxxyy`` set the bit rate, ``Mxxxxxxxx``/``mxxxxxxxx`` the
      acceptance code/mask, ``Zn`` timestamps: only while the channel is closed;
    * ``O`` / ``L`` (listen only) open a closed channel whose bit rate is set; ``C`` closes
      an open one;
    * ``tiiil dd..`` (id 000..7FF), ``Tiiiiiiiil dd..`` (id up to 1FFFFFFF), ``riiil``,
      ``Riiiiiiiil``: only while open in normal mode; length 0..8 and exactly that many data
      bytes in hex; a remote frame goes on the bus as a remote frame, an extended one as
      extended (the sensor, on standard id 0x64, ignores both);
    * ``F`` reads the status flags (``Fxx`` CR; open only), ``V``/``v``/``N`` version and
      serial number; any other command, a line over 32 characters, non-ASCII: BELL.

    Received frames go to the host as ``tiiildd..`` lines (plus a 4-digit millisecond
    timestamp after ``Z1``). When the host does not read and the pty buffer is full, whole
    frames are lost (as a USB CDC adapter loses whole frames), never half lines; the loss
    sets the data-overrun flag (bit 3), which ``F`` reports and clears.
    """

    def __init__(self, port: PtyPort | None = None, link: str | None = None,
                 clock: Callable[[], float] | None = None) -> None:
        self.port = port or PtyPort(link)
        self._rx: queue.SimpleQueue[RxFrame] = queue.SimpleQueue()
        self._buf = bytearray()
        self._discarding = False
        self._time = clock or time.monotonic
        self.bitrate_code = ""
        self.mode = ""  #: "" closed, "O" open, "L" listen only
        self.timestamps = False
        self.status_flags = 0
        self.bells = 0  #: commands refused with BELL
        self.closed = False
        self._thread = threading.Thread(target=self._reader, name="slcan-mock", daemon=True)
        self._thread.start()

    @property
    def path(self) -> str:
        return self.port.name

    @property
    def bus_open(self) -> bool:
        return bool(self.mode)

    def _reader(self) -> None:
        while not self.closed:
            data = self.port.read(0.05)
            if data:
                self.receive(data)
            self.port.flush_pending()  # finish a line a full pty took only part of

    def receive(self, data: bytes) -> None:
        """Bytes from the host: split into CR-terminated commands and answer each."""
        buf = self._buf
        buf.extend(data)
        while True:
            i = buf.find(b"\r")
            if i < 0:
                if len(buf) > _MAX_LINE:  # over-long line: refuse it once, drop it up to its CR
                    if not self._discarding:
                        self._answer(_BELL)
                    self._discarding = True
                    buf.clear()
                return
            raw = bytes(buf[:i])
            del buf[: i + 1]
            if self._discarding:
                self._discarding = False
                continue
            if len(raw) > _MAX_LINE:
                self._answer(_BELL)
                continue
            try:
                line = raw.decode("ascii")
            except UnicodeDecodeError:
                self._answer(_BELL)
                continue
            self._answer(self._command(line))

    def _answer(self, reply: bytes) -> None:
        if reply == _BELL:
            self.bells += 1
        self._write([reply])

    def _command(self, line: str) -> bytes:
        if not line:
            return _OK  # an empty command (python-can sends one for "no data bit rate")
        c, arg = line[0], line[1:]
        if c in "tTrR":
            return self._transmit(c, arg)
        closed = not self.mode
        if c == "S":
            if closed and len(arg) == 1 and arg in "012345678":
                self.bitrate_code = line
                return _OK
            return _BELL
        if c == "s":
            if closed and _hex(arg, 4) is not None:
                self.bitrate_code = line
                return _OK
            return _BELL
        if c in "Mm":
            return _OK if closed and _hex(arg, 8) is not None else _BELL
        if c == "Z":
            if closed and arg in ("0", "1"):
                self.timestamps = arg == "1"
                return _OK
            return _BELL
        if c in "OL":
            if closed and not arg and self.bitrate_code:
                self.mode = c
                return _OK
            return _BELL
        if c == "C":
            if not closed and not arg:
                self.mode = ""
                return _OK
            return _BELL
        if c == "F":
            if closed or arg:
                return _BELL
            flags, self.status_flags = self.status_flags, 0
            return f"F{flags:02X}\r".encode()
        if c == "V" and not arg:
            return b"V1013\r"
        if c == "v" and not arg:
            return b"v1013\r"
        if c == "N" and not arg:
            return b"NMOCK\r"
        return _BELL

    def _transmit(self, c: str, arg: str) -> bytes:
        if self.mode != "O":  # closed, or listen only: nothing may be sent
            return _BELL
        extended = c in "TR"
        nid = 8 if extended else 3
        fid = _hex(arg[:nid], nid)
        if fid is None or fid > (0x1FFFFFFF if extended else 0x7FF) or len(arg) < nid + 1:
            return _BELL
        dlc_text, payload = arg[nid], arg[nid + 1:]
        if dlc_text not in "012345678":
            return _BELL
        dlc = int(dlc_text)
        if c in "rR":
            if payload:
                return _BELL
            frame = RxFrame(fid, b"", extended, True)
        else:
            if len(payload) != 2 * dlc or (payload and _hex(payload, 2 * dlc) is None):
                return _BELL
            frame = RxFrame(fid, bytes.fromhex(payload), extended, False)
        self._rx.put(frame)
        return b"Z\r" if extended else b"z\r"

    def _write(self, chunks: Sequence[bytes]) -> None:
        lost = self.port.write_frames(chunks)
        if lost:
            self.status_flags |= _FLAG_DATA_OVERRUN

    def _line_out(self, fid: int, data: bytes) -> str:
        line = f"t{fid:03X}{len(data)}{data.hex().upper()}"
        if self.timestamps:
            line += f"{int(self._time() * 1000) % 60000:04X}"
        return line

    def send(self, frames: Sequence[Frame], faults: Faults, stamp_s: float | None = None) -> None:
        """Frames from the sensor onto the bus: to the host while the channel is open (SLCAN carries
        no stamp: ``stamp_s`` is ignored)."""
        parts = []
        g = faults.take_garbage()
        if g:
            parts.append(faults.random_bytes(g))
        for fid, data in frames:
            if faults.take_drop():
                continue
            line = self._line_out(fid, data)
            if faults.take_corrupt():
                k = 5 + faults.rng.randrange(max(1, 2 * len(data)))
                line = line[:k] + "G" + line[k + 1:]  # not a hex digit: the host cannot parse it
            parts.append(line.encode() + b"\r")
        if self.mode:
            self._write(parts)

    def recv(self, timeout_s: float) -> list[RxFrame]:
        out = []
        try:
            out.append(self._rx.get(timeout=timeout_s))
            while True:
                out.append(self._rx.get_nowait())
        except queue.Empty:
            pass
        return out

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.port.close()


class MockRFT(StreamingSensorMock):
    """Runs an :class:`RFTDevice` on a transport: a command thread and a stream thread.

    ``on_sample(t_ns, wrench)`` (optional) is called right after each stream sample is
    written, with the mock clock's time; the benchmark uses it for latency.
    """

    thread_names = ("rft-mock-cmd", "rft-mock-stream")

    def __init__(self, transport: VirtualCanTransport | SlcanPtyTransport, source: Callable[[], Sequence[float]],
                 clock: Clock | None = None, faults: Faults | None = None,
                 on_sample: Callable[[int, Sequence[float]], None] | None = None, **device_kw: object) -> None:
        super().__init__(clock, faults, on_sample)
        self.transport = transport
        self.device = RFTDevice(source, **device_kw)  # type: ignore[arg-type]
        self._send_lock = threading.Lock()

    def _send(self, frames: Sequence[Frame]) -> None:
        with self._send_lock:
            self.transport.send(frames, self.faults)

    def _close_link(self) -> None:
        self.transport.close()

    def _serve(self) -> None:
        while self._running.is_set() and not self._check_disconnect():
            try:
                frames = self.transport.recv(0.02)
            except Exception:
                if self.transport.closed:
                    return
                raise
            for f in frames:
                # the sensor takes standard-id data frames on its receive id only
                if f.arbitration_id != self.device.rx_id or f.is_extended_id or f.is_remote_frame:
                    continue
                was = self.device.streaming
                reply = self.device.handle(f.data)
                if reply:
                    self._send(reply)
                if self.device.streaming and not was:
                    self._wake.set()

    def _is_streaming(self) -> bool:
        return self.device.streaming

    def _stream_rate_hz(self) -> float:
        return self.device.rate_hz

    def _send_sample(self) -> Sequence[float] | None:
        # RFT: a drop fault loses single CAN frames inside the transport; the sample still counts as sent
        frames, w = self.device.ft_frames()
        with self._send_lock:
            self.transport.send(frames, self.faults, stamp_s=self.sample_due_wall_s)
        return w


def virtual_rft(channel: str, source: Callable[[], Sequence[float]], clock: Clock | None = None,
                faults: Faults | None = None, **kw: object) -> MockRFT:
    """A mock RFT on python-can's ``virtual`` bus ``channel`` (not started)."""
    return MockRFT(VirtualCanTransport(channel), source, clock, faults, **kw)  # type: ignore[arg-type]


def pipe_rft(path: str, source: Callable[[], Sequence[float]], clock: Clock | None = None,
             faults: Faults | None = None, **kw: object) -> MockRFT:
    """A mock RFT listening on a :class:`mock_hw.canpipe.PipeBus` socket at ``path`` (not started);
    the client opens ``can:feelit_pipe:<path>`` (another process may)."""
    from .canpipe import PipeBus

    return MockRFT(VirtualCanTransport(path, PipeBus(path, listen=True)), source, clock, faults,  # type: ignore
                   **kw)


def slcan_rft(source: Callable[[], Sequence[float]], clock: Clock | None = None, faults: Faults | None = None,
              link: str | None = None, **kw: object) -> MockRFT:
    """A mock RFT behind a mock SLCAN adapter on a new pty (not started); connect to
    ``mock.transport.path`` with ``interface="slcan"``."""
    return MockRFT(SlcanPtyTransport(link=link), source, clock, faults, **kw)  # type: ignore[arg-type]

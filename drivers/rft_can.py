"""Robotous RFT40 / RFT60 / RFT80 six-axis force-torque sensors over CAN (python-can).

Works over any python-can interface (``socketcan``, ``slcan``, ``pcan``, ``virtual``, ...):
the driver only sends and receives standard 8-byte CAN frames.

Protocol sources (facts only; the code is our own):

* Robotous, *RFT Series 6-Axis Force Torque Sensor, Installation and Operation Manual*
  (rev. 1.8), section 3.2 "Communication Packets" (command data field 8 bytes, response
  data field 16 bytes), 3.3 "Basic Operation" (the sensor idles until "Start F/T Data
  Output" [0x0B]; parameters may only be set after "Stop F/T Data Output" [0x0C]; "Set
  Bias" [0x11] is accepted while streaming; start/stop/bias are not saved), 3.4 "Default
  Setting of Communication" (CAN 2.0 standard identifiers, 1 Mbit/s, the sensor receives
  on id 0x64 and transmits on ids 0x01 and 0x02, filter off, 200 Hz output).
* Robotous's public SDK header ``RFT_IF_PACKET_Rev1.2.h`` and ``RFT_CAN_IF`` (shipped in
  the ROS ``rft_sensor_serial`` packages): command codes 1..18, output-rate codes 0..8,
  filter cutoff codes 1..14, set-command reply ``[cmd, result, error code]`` with error
  codes 0 none / 1 unsupported / 2 range / 3 EEPROM, the F/T reply layout (byte 0 the
  command, bytes 1..12 six big-endian int16 Fx Fy Fz Tx Ty Tz, byte 13 the overload bits
  Fx 0x20 Fy 0x10 Fz 0x08 Tx 0x04 Ty 0x02 Tz 0x01), the 16-byte reply sent as two CAN
  frames (first on TX id #1, second on TX id #2), and the default dividers: force = raw /
  50 (N), torque = raw / 2000 (Nm) (``FORCE_DIVIDER`` / ``TORQUE_DIVIDER``, which
  Robotous's ROS nodes use unchanged, "for more information refer to the RFT sensor
  manual"). The manual's per-model divider table was not available to us: if your
  model's data sheet gives other values (e.g. a torque divider of 1000), pass
  ``force_divider`` / ``torque_divider``; :attr:`DeviceInfo.extra` records the ones used.

Frames and units: forces N, torques Nm, in the sensor frame printed on the housing.

Reconnect policy: the driver never reconnects by itself. When the CAN interface reports
an error (adapter unplugged, tty gone: python-can raises ``CanOperationError``) the
reader thread stops, :attr:`~drivers.base.ForceTorqueSensor.error` holds a
:class:`~drivers.errors.ConnectionLost`, :meth:`wait_for_sample` and :meth:`tare` raise
it, and staleness callbacks fire. Call ``stop()`` then ``start()`` to reconnect (``start``
re-identifies and re-configures the sensor). On buses without a link state (``virtual``,
a sensor unplugged from a healthy socketcan bus) a vanished sensor shows up as *stale*.
"""
from __future__ import annotations

import logging
import struct
from dataclasses import dataclass
from typing import Any, Sequence

import can

from .base import ForceTorqueSensor, RawWrench
from .clock import Clock, clock_and_wall, real_time_factor
from .errors import ConnectionLost, DeviceNotFound, DeviceTimeout, ProtocolError, SpecError, WrongDevice
from .types import DeviceInfo, WrenchStatus

__all__ = [
    "RFTSensor", "RFTFrameDecoder", "decode_ft_field", "encode_ft_field", "command_field",
    "OUTPUT_RATE_CODES", "FILTER_CUTOFF_CODES", "OVERLOAD_BITS",
    "CMD_READ_MODEL", "CMD_READ_SERIAL", "CMD_READ_FIRMWARE", "CMD_SET_FILTER", "CMD_READ_FILTER",
    "CMD_FT_ONCE", "CMD_FT_START", "CMD_FT_STOP", "CMD_SET_RATE", "CMD_READ_RATE", "CMD_SET_BIAS",
    "CMD_READ_OVERLOAD_COUNT", "DEFAULT_RX_ID", "DEFAULT_TX_IDS", "FORCE_DIVIDER", "TORQUE_DIVIDER",
]

log = logging.getLogger(__name__)

#: an interface receive stamp older than this (s) is not trusted (a stale or unsynchronised clock):
#: the sample is then stamped on arrival
_MAX_STAMP_AGE_S = 0.5

# command codes (SDK header RFT_IF_PACKET_Rev1.2.h; manual §3.3 gives 0x0B, 0x0C, 0x11)
CMD_READ_MODEL = 0x01
CMD_READ_SERIAL = 0x02
CMD_READ_FIRMWARE = 0x03
CMD_SET_ID = 0x04
CMD_READ_ID = 0x05
CMD_SET_FILTER = 0x08
CMD_READ_FILTER = 0x09
CMD_FT_ONCE = 0x0A
CMD_FT_START = 0x0B
CMD_FT_STOP = 0x0C
CMD_SET_RATE = 0x0F
CMD_READ_RATE = 0x10
CMD_SET_BIAS = 0x11
CMD_READ_OVERLOAD_COUNT = 0x12

#: manual §3.4: the sensor listens on 0x64 and answers on 0x01 then 0x02
DEFAULT_RX_ID = 0x64
DEFAULT_TX_IDS = (0x01, 0x02)
FORCE_DIVIDER = 50.0
TORQUE_DIVIDER = 2000.0

#: continuous output rate (Hz) -> code (SDK ``OUTPUT_FRQ_*``; code 6 is a 3 ms period)
OUTPUT_RATE_CODES: dict[int, int] = {10: 1, 20: 2, 50: 3, 100: 4, 200: 5, 333: 6, 500: 7, 1000: 8}
#: first-order low-pass cutoff (Hz) -> code (SDK ``CUTOFF_*``); filter type 1, type 0 = off
FILTER_CUTOFF_CODES: dict[int, int] = {1: 1, 2: 2, 3: 3, 5: 4, 10: 5, 20: 6, 30: 7, 40: 8, 50: 9,
                                       100: 10, 150: 11, 200: 12, 300: 13, 500: 14}
#: overload status byte bits -> our status flags
OVERLOAD_BITS: dict[int, WrenchStatus] = {
    0x20: WrenchStatus.OVERLOAD_FX, 0x10: WrenchStatus.OVERLOAD_FY, 0x08: WrenchStatus.OVERLOAD_FZ,
    0x04: WrenchStatus.OVERLOAD_TX, 0x02: WrenchStatus.OVERLOAD_TY, 0x01: WrenchStatus.OVERLOAD_TZ,
}
_ERROR_CODES = {1: "command not supported", 2: "value out of range", 3: "EEPROM write failed"}


def _status_of(bits: int) -> WrenchStatus:
    s = WrenchStatus.OK
    for bit, flag in OVERLOAD_BITS.items():
        if bits & bit:
            s |= flag
    return s


_STATUS_TABLE: tuple[WrenchStatus, ...] = tuple(_status_of(b) for b in range(256))
_FT = struct.Struct(">6hB")


def decode_ft_field(field: bytes | bytearray, force_divider: float = FORCE_DIVIDER,
                    torque_divider: float = TORQUE_DIVIDER) -> tuple[tuple[float, float, float], tuple[float, float, float], WrenchStatus]:
    """Decode a 16-byte F/T reply data field: ``(force_n, torque_nm, status)``."""
    fx, fy, fz, tx, ty, tz, ov = _FT.unpack_from(field, 1)
    return ((fx / force_divider, fy / force_divider, fz / force_divider),
            (tx / torque_divider, ty / torque_divider, tz / torque_divider), _STATUS_TABLE[ov])


def encode_ft_field(wrench: Sequence[float], overload_bits: int = 0, force_divider: float = FORCE_DIVIDER,
                    torque_divider: float = TORQUE_DIVIDER, command: int = CMD_FT_START) -> bytes:
    """Inverse of :func:`decode_ft_field` (used by the mock): values rounded, clipped to int16."""
    raw = [round(w * (force_divider if i < 3 else torque_divider)) for i, w in enumerate(wrench)]
    raw = [max(-32768, min(32767, r)) for r in raw]
    return bytes([command]) + _FT.pack(*raw, overload_bits & 0xFF) + b"\x00\x00"


def command_field(code: int, *args: int) -> bytes:
    """An 8-byte command data field: the code, its parameters, zero padding."""
    if len(args) > 7:
        raise ValueError("an RFT command carries at most 7 parameter bytes")
    return bytes([code, *args]) + bytes(7 - len(args))


@dataclass(slots=True)
class _Counts:
    framing: int = 0
    drops: int = 0
    resyncs: int = 0


class RFTFrameDecoder:
    """Reassembles the two-frame replies of one sensor and decodes F/T replies.

    ``feed(msg)`` returns ``("ft", (force, torque, status))`` for a complete F/T reply,
    ``("reply", field16)`` for any other complete reply, or ``None``. A first frame that
    replaces an unfinished one, a second frame with no first one, or a frame shorter than
    8 bytes is a framing error; the unfinished reply is dropped and counted, and decoding
    resynchronises on the next first frame.
    """

    __slots__ = ("tx1", "tx2", "fdiv", "tdiv", "_first", "counts")

    def __init__(self, tx_ids: tuple[int, int] = DEFAULT_TX_IDS, force_divider: float = FORCE_DIVIDER,
                 torque_divider: float = TORQUE_DIVIDER) -> None:
        self.tx1, self.tx2 = tx_ids
        self.fdiv = force_divider
        self.tdiv = torque_divider
        self._first: bytes | None = None
        self.counts = _Counts()

    def reset(self) -> None:
        self._first = None

    def feed(self, arbitration_id: int, data: bytes | bytearray) -> tuple[str, Any] | None:
        if arbitration_id == self.tx1:
            if len(data) != 8:
                self._bad(data_loss=self._first is not None)
                return None
            if self._first is not None:  # the previous reply never got its second half
                self._bad(data_loss=True)
            self._first = bytes(data)
            return None
        if arbitration_id == self.tx2:
            first = self._first
            if first is None or len(data) != 8:
                self._bad(data_loss=True)
                return None
            self._first = None
            field = first + bytes(data)
            if field[0] == CMD_FT_START or field[0] == CMD_FT_ONCE:
                return "ft", decode_ft_field(field, self.fdiv, self.tdiv)
            return "reply", field
        return None  # another node on the bus

    def _bad(self, data_loss: bool) -> None:
        c = self.counts
        c.framing += 1
        c.resyncs += 1
        if data_loss:
            c.drops += 1
        self._first = None


class RFTSensor(ForceTorqueSensor):
    """A Robotous RFT sensor on a CAN bus.

    ``RFTSensor("socketcan", "can0")``, ``RFTSensor("slcan", "/dev/ttyACM0", sleep_after_open=0)``,
    ``RFTSensor("virtual", "test")``. Extra keyword arguments go to ``can.Bus``.

    :param rate_hz: continuous output rate, one of :data:`OUTPUT_RATE_CODES`
    :param filter_cutoff_hz: the sensor's first-order low-pass cutoff, or ``None`` for off
    :param force_divider: raw counts per newton (manual: model dependent, default 50)
    :param torque_divider: raw counts per newton-metre (default 2000)
    """

    def __init__(self, interface: str, channel: str, bitrate: int | None = 1_000_000, *,
                 rate_hz: int = 1000, filter_cutoff_hz: int | None = None,
                 rx_id: int = DEFAULT_RX_ID, tx_ids: tuple[int, int] = DEFAULT_TX_IDS,
                 force_divider: float = FORCE_DIVIDER, torque_divider: float = TORQUE_DIVIDER,
                 command_timeout_s: float = 0.5, clock: Clock | None = None, stale_after_s: float = 0.020,
                 address: str = "", bus: can.BusABC | None = None, **bus_kwargs: Any) -> None:
        super().__init__(clock=clock, stale_after_s=stale_after_s)
        if rate_hz not in OUTPUT_RATE_CODES:
            raise ValueError(f"RFT output rate {rate_hz} Hz not supported; choose one of {sorted(OUTPUT_RATE_CODES)}")
        if filter_cutoff_hz is not None and filter_cutoff_hz not in FILTER_CUTOFF_CODES:
            raise ValueError(f"RFT filter cutoff {filter_cutoff_hz} Hz not supported; "
                             f"choose one of {sorted(FILTER_CUTOFF_CODES)} or None")
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.rate_hz = rate_hz
        self.nominal_rate_hz = float(rate_hz)
        self.filter_cutoff_hz = filter_cutoff_hz
        self.rx_id = rx_id
        self.tx_ids = tx_ids
        self.command_timeout_s = command_timeout_s
        self.address = address or f"can:{interface}:{channel}" + (
            f"@{bitrate}" if bitrate and interface != "virtual" else "")
        self._bus_kwargs = bus_kwargs
        self._external_bus = bus
        self._bus: can.BusABC | None = None
        self._dec = RFTFrameDecoder(tx_ids, force_divider, torque_divider)
        self._replies: list[bytes] = []
        self._streaming = False

    # ------------------------------------------------------------------ bus helpers
    def _open_bus(self) -> can.BusABC:
        if self._external_bus is not None:
            return self._external_bus
        kw = dict(self._bus_kwargs)
        if self.bitrate is not None and self.interface != "virtual":
            kw["bitrate"] = self.bitrate
        try:
            return can.Bus(interface=self.interface, channel=self.channel, **kw)
        except (can.CanInterfaceNotImplementedError, ImportError) as e:
            raise SpecError(f"python-can interface {self.interface!r} is not usable here: {e}") from e
        except (can.CanError, OSError, ValueError) as e:
            raise DeviceNotFound(f"cannot open CAN interface {self.address}: {e}") from e

    def _send(self, field: bytes) -> None:
        assert self._bus is not None
        try:
            self._bus.send(can.Message(arbitration_id=self.rx_id, data=field, is_extended_id=False), timeout=0.1)
        except (can.CanError, OSError) as e:
            raise ConnectionLost(f"CAN send on {self.address} failed: {e}") from e

    def _recv(self, timeout_s: float) -> can.Message | None:
        assert self._bus is not None
        try:
            return self._bus.recv(timeout_s)
        except can.CanError as e:
            if not isinstance(e.__cause__, (ValueError, IndexError)):
                raise ConnectionLost(f"CAN interface {self.address} failed: {e}") from e
            # python-can 4.6 slcan: a non-ASCII byte on the serial line fails the line decode
            # *before* its buffer is cleared, so every later line would fail too: clear it
            buf = getattr(self._bus, "_buffer", None)
            if isinstance(buf, bytearray):
                buf.clear()
            self._dec.counts.framing += 1
            log.debug("garbled line from %s: %s", self.address, e.__cause__)
            return None
        except OSError as e:
            raise ConnectionLost(f"CAN interface {self.address} failed: {e}") from e
        except (ValueError, IndexError) as e:  # an adapter's serial line garbled (slcan parsing)
            self._dec.counts.framing += 1
            log.debug("unparseable frame from %s: %s", self.address, e)
            return None

    def _command(self, code: int, *args: int, name: str, expect_reply: bool = True) -> bytes | None:
        """Send one command; wait for its 16-byte reply (idle sensor only)."""
        self._send(command_field(code, *args))
        if not expect_reply:
            return None
        deadline = self.clock.monotonic_ns() + int(self.command_timeout_s * 1e9)
        got_other = False
        while True:
            left = (deadline - self.clock.monotonic_ns()) * 1e-9
            if left <= 0:
                break
            msg = self._recv(min(left, 0.05))
            if msg is None or msg.is_error_frame or msg.is_remote_frame:
                continue
            r = self._dec.feed(msg.arbitration_id, msg.data)
            if r is None:
                continue
            kind, val = r
            if kind == "reply" and val[0] == code:
                return val
            got_other = True
        if got_other:
            raise WrongDevice(f"{self.address}: no valid reply to '{name}' (0x{code:02X}): "
                              "frames on the sensor's ids, but not an RFT reply")
        raise DeviceTimeout(f"{self.address}: no reply to '{name}' (0x{code:02X}) within "
                            f"{self.command_timeout_s:.2f} s (sensor powered, ids 0x{self.rx_id:X}/"
                            f"0x{self.tx_ids[0]:X}/0x{self.tx_ids[1]:X}, bitrate?)")

    def _set(self, code: int, *args: int, name: str) -> None:
        reply = self._command(code, *args, name=name)
        assert reply is not None
        result, err = reply[1], reply[2]
        if err != 0 or result == 0:
            raise ProtocolError(f"{self.address}: sensor refused '{name}': "
                                f"{_ERROR_CODES.get(err, f'error code {err}')}")

    @staticmethod
    def _text(field: bytes) -> str:
        return field[1:16].split(b"\x00", 1)[0].decode("ascii", "replace").strip()

    def _drain(self, quiet_s: float = 0.02, max_s: float = 0.5) -> None:
        """Discard frames until the bus has been quiet for ``quiet_s`` (real time)."""
        t_end = self.clock.monotonic_ns() + int(max_s * 1e9)
        while self.clock.monotonic_ns() < t_end:
            if self._recv(quiet_s) is None:
                break
        self._dec.reset()

    # ------------------------------------------------------------------ backend hooks
    def _open(self) -> DeviceInfo:
        self._bus = self._open_bus()
        try:
            self._dec = RFTFrameDecoder(self.tx_ids, self._dec.fdiv, self._dec.tdiv)
            self._send(command_field(CMD_FT_STOP))  # it may still stream from an earlier session
            self._drain()
            model = self._text(self._command(CMD_READ_MODEL, name="read model name"))  # type: ignore[arg-type]
            if not model.upper().startswith("RFT"):
                raise WrongDevice(f"{self.address}: model name {model!r} is not a Robotous RFT sensor")
            serial = self._text(self._command(CMD_READ_SERIAL, name="read serial number"))  # type: ignore[arg-type]
            firmware = self._text(self._command(CMD_READ_FIRMWARE, name="read firmware version"))  # type: ignore[arg-type]
            self._set(CMD_SET_RATE, OUTPUT_RATE_CODES[self.rate_hz], name=f"set output rate {self.rate_hz} Hz")
            if self.filter_cutoff_hz is None:
                self._set(CMD_SET_FILTER, 0, 0, name="set filter off")
            else:
                self._set(CMD_SET_FILTER, 1, FILTER_CUTOFF_CODES[self.filter_cutoff_hz],
                          name=f"set low-pass {self.filter_cutoff_hz} Hz")
            self._send(command_field(CMD_FT_START))
            self._streaming = True
        except ConnectionLost as e:  # e.g. socketcan "transmit buffer full": nobody acknowledges
            self._shutdown_bus()
            raise DeviceNotFound(f"{self.address}: cannot talk to the sensor: {e}") from e
        except BaseException:
            self._shutdown_bus()
            raise
        log.info("RFT %s serial %s firmware %s on %s at %d Hz", model, serial, firmware, self.address, self.rate_hz)
        return DeviceInfo(kind="rft-can", model=model, serial=serial, firmware=firmware, address=self.address,
                          extra={"rate_hz": str(self.rate_hz),
                                 "filter_cutoff_hz": str(self.filter_cutoff_hz or "off"),
                                 "force_divider": str(self._dec.fdiv), "torque_divider": str(self._dec.tdiv)})

    def _read(self, timeout_s: float) -> Sequence[RawWrench]:
        """Decode what the bus holds. A sample is stamped with the interface's receive time of its
        second frame (python-can's ``msg.timestamp``: kernel time on SocketCAN, the adapter's on
        most hardware interfaces) moved onto the driver's clock, so a reader thread that was late
        does not shift the stamps; where the stamp is not plausible (older than
        :data:`_MAX_STAMP_AGE_S`, in the future, or the clock is not tied to real time) the base
        class stamps the sample on arrival."""
        out: list[RawWrench] = []
        msg = self._recv(timeout_s)
        if msg is None:
            return out
        feed = self._dec.feed
        factor = real_time_factor(self.clock)
        now_ns, now_wall = clock_and_wall(self.clock)
        while msg is not None:
            if not (msg.is_error_frame or msg.is_remote_frame):
                r = feed(msg.arbitration_id, msg.data)
                if r is not None and r[0] == "ft":
                    f, t, st = r[1]
                    stamp = None
                    age_s = now_wall - msg.timestamp
                    if age_s < 0.0:  # received while this read drained the bus: take "now" again
                        now_ns, now_wall = clock_and_wall(self.clock)
                        age_s = now_wall - msg.timestamp
                    if factor is not None and 0.0 <= age_s < _MAX_STAMP_AGE_S:
                        stamp = now_ns - int(age_s * 1e9 * factor)
                    out.append(RawWrench(f, t, None, st, stamp))
            if len(out) >= 256:
                break
            msg = self._recv(0.0)
        c = self._dec.counts
        if c.framing or c.drops or c.resyncs:
            self._count(drops=c.drops, framing=c.framing, resyncs=c.resyncs)
            c.framing = c.drops = c.resyncs = 0
        return out

    def _device_bias(self) -> bool:
        self._send(command_field(CMD_SET_BIAS, 1))  # manual §3.3: accepted while streaming, no reply
        return True

    def _close(self) -> None:
        if self._bus is None:
            return
        try:
            if self._streaming:
                self._send(command_field(CMD_FT_STOP))
        except ConnectionLost:
            pass
        finally:
            self._streaming = False
            self._shutdown_bus()

    def _shutdown_bus(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None and bus is not self._external_bus:
            try:
                bus.shutdown()
            except Exception:
                log.debug("error shutting down %s", self.address, exc_info=True)
                # python-can 4.6 slcan writes "C" before closing its tty; when the adapter is
                # gone that write fails and the tty stays open: close it so reconnects don't leak
                port = getattr(bus, "serialPortOrig", None)
                if port is not None:
                    try:
                        port.close()
                    except Exception:
                        pass


def can_interfaces() -> frozenset[str]:
    """The python-can interface names this installation knows (``socketcan``, ``slcan``, ``virtual``, ...)."""
    from can.interfaces import VALID_INTERFACES

    return frozenset(VALID_INTERFACES)

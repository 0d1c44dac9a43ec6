"""Timestamped sample types shared by every driver, the logs and the probe.

Conventions (all drivers):

* ``host_ns``: host monotonic receive time in nanoseconds (``Clock.monotonic_ns``).
  Add the session's ``wall_offset_ns`` (logged once as metadata) for wall time.
* ``seq``: the driver's own sequence number, 0, 1, 2, ... per started stream;
  gaps never occur in ``seq`` (lost device frames show up as device-counter gaps
  and in the ``drops`` counter).
* Forces in newtons, torques in newton-metres, float64, in the *sensor frame*
  (for the UR's built-in sensor: the base frame, as RTDE ``actual_TCP_force``).
* Poses are UR-style ``(x, y, z, rx, ry, rz)``: metres and an axis-angle rotation
  vector in radians, TCP in the robot base frame. Speeds: m/s and rad/s.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field

__all__ = [
    "Vec3",
    "Vec6",
    "WrenchStatus",
    "WrenchSample",
    "RobotMode",
    "SafetyMode",
    "GuardState",
    "ArmState",
    "DeviceInfo",
    "SensorHealth",
]

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]


class WrenchStatus(enum.IntFlag):
    """Per-sample status bits of a wrench sample."""

    OK = 0
    OVERLOAD_FX = 1 << 0
    OVERLOAD_FY = 1 << 1
    OVERLOAD_FZ = 1 << 2
    OVERLOAD_TX = 1 << 3
    OVERLOAD_TY = 1 << 4
    OVERLOAD_TZ = 1 << 5
    #: a channel sits at the end of the converter's range (value not trustworthy)
    SATURATED = 1 << 6
    #: the device reported a fault of its own
    DEVICE_ERROR = 1 << 7

    @property
    def overloaded(self) -> bool:
        return bool(self & 0x3F)


@dataclass(frozen=True, slots=True)
class WrenchSample:
    """One force-torque sample as the device reported it (no software bias removed).

    ``device_counter`` is the device's own counter or time stamp when it has one
    (RTDE controller time in microseconds for the UR), else ``None``.
    """

    host_ns: int
    seq: int
    force_n: Vec3
    torque_nm: Vec3
    device_counter: int | None = None
    status: WrenchStatus = WrenchStatus.OK

    def wrench(self) -> Vec6:
        """``(fx, fy, fz, tx, ty, tz)`` in N and Nm."""
        return (*self.force_n, *self.torque_nm)  # type: ignore[return-value]


class RobotMode(enum.IntEnum):
    """UR robot mode, RTDE output ``robot_mode`` (RTDE guide, robot mode table)."""

    NO_CONTROLLER = -1
    DISCONNECTED = 0
    CONFIRM_SAFETY = 1
    BOOTING = 2
    POWER_OFF = 3
    POWER_ON = 4
    IDLE = 5
    BACKDRIVE = 6
    RUNNING = 7
    UPDATING_FIRMWARE = 8


class SafetyMode(enum.IntEnum):
    """UR safety mode, RTDE output ``safety_mode`` (RTDE guide, safety mode table)."""

    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    RECOVERY = 4
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    VIOLATION = 8
    FAULT = 9
    VALIDATE_JOINT_ID = 10
    UNDEFINED_SAFETY_MODE = 11
    AUTOMATIC_MODE_SAFEGUARD_STOP = 12
    SYSTEM_THREE_POSITION_ENABLING_STOP = 13

    @property
    def allows_motion(self) -> bool:
        return self in (SafetyMode.NORMAL, SafetyMode.REDUCED)


class GuardState(enum.IntEnum):
    """The controller-side force guard's output register (``drivers.ur_guard``)."""

    NOT_RUNNING = 0  #: no guard in the running script (or the script has not started)
    ARMED = 1  #: the guard thread runs and watches the TCP force
    TRIPPED = 2  #: the force exceeded the ceiling; the guard ended the program


@dataclass(frozen=True, slots=True)
class ArmState:
    """One arm state sample (RTDE output recipe), TCP in the base frame."""

    host_ns: int
    seq: int
    tcp_pose: Vec6
    tcp_speed: Vec6
    joint_positions_rad: Vec6
    robot_mode: RobotMode
    safety_mode: SafetyMode
    #: the arm's own TCP wrench (``actual_TCP_force``, base frame), if it has one
    tcp_wrench: Vec6 | None = None
    #: controller time in seconds since controller start (RTDE ``timestamp``)
    device_time_s: float | None = None
    joint_velocities_rad_s: Vec6 | None = None
    #: whether a program (ur_rtde's control script) is running
    program_running: bool | None = None
    #: the controller-side force guard's register (``drivers.ur_guard.GuardState``: 0 none, 1 armed,
    #: 2 tripped), None for arms without one
    guard_state: int | None = None


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """Identity of a connected device, logged as session metadata."""

    kind: str  #: "rft-can", "ft300-serial", "ur-ft", "ur-arm", ...
    model: str = ""
    serial: str = ""
    firmware: str = ""
    address: str = ""  #: the spec string it was opened with
    extra: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class SensorHealth:
    """Snapshot of a stream's health counters."""

    samples: int = 0  #: samples published
    drops: int = 0  #: device frames known lost (counter gaps) plus queue overflows
    crc_errors: int = 0
    framing_errors: int = 0
    resyncs: int = 0
    stale_events: int = 0  #: times the stream went silent longer than the staleness limit
    last_host_ns: int | None = None

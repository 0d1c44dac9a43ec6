"""One frozen dataclass per logged record type, mirroring the ROS 2 definitions.

Every class names its ROS 2 type in ``ROS_TYPE``, converts itself to the nested
dict the CDR encoder takes (:meth:`to_ros`) and back from a decoded message
(:meth:`from_ros`, which accepts ``mcap_ros2`` and ``rosbags`` objects alike).
Construction checks and normalises every field (numbers to ``float``/``int``,
sequences to tuples of the right length), so a wrong or missing field is an
immediate ``ValueError`` in the caller rather than a silent zero in the file.

Conventions: ``stamp_ns`` is the header stamp in nanoseconds (device time when
the device has one, else host time; see ``docs/logs.md``); poses are in
metres, quaternions ``(x, y, z, w)``, forces newtons, torques newton-metres,
speeds m/s and rad/s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields as dc_fields
from typing import Any, ClassVar, Sequence

__all__ = [
    "Message",
    "WrenchStamped",
    "Wrench",
    "PoseStamped",
    "TwistStamped",
    "JointState",
    "Image",
    "CameraInfo",
    "PointField",
    "PointCloud2",
    "TransformStamped",
    "TFMessage",
    "ProbeEvent",
    "FrictionSample",
    "ProbeResult",
    "RegionBeliefMsg",
    "WrenchStatusMsg",
    "ArmStatus",
    "MapTouchMsg",
    "MESSAGE_TYPES",
    "message_class",
    "stamp_to_ros",
    "stamp_from_ros",
    "rotvec_to_quat",
    "quat_to_rotvec",
]

_NS = 1_000_000_000


def stamp_to_ros(stamp_ns: int) -> dict[str, int]:
    """Nanoseconds -> ``builtin_interfaces/Time`` dict (``nanosec`` always in [0, 1e9))."""
    sec, nsec = divmod(stamp_ns, _NS)
    return {"sec": sec, "nanosec": nsec}


def stamp_from_ros(stamp: Any) -> int:
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def rotvec_to_quat(r: Sequence[float]) -> tuple[float, float, float, float]:
    """UR axis-angle rotation vector (rad) -> unit quaternion ``(x, y, z, w)``."""
    rx, ry, rz = (float(v) for v in r)
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        # first-order expansion: sin(a/2)/a -> 1/2
        return (0.5 * rx, 0.5 * ry, 0.5 * rz, 1.0)
    s = math.sin(0.5 * angle) / angle
    return (rx * s, ry * s, rz * s, math.cos(0.5 * angle))


def quat_to_rotvec(q: Sequence[float]) -> tuple[float, float, float]:
    """Quaternion ``(x, y, z, w)`` -> rotation vector (rad), angle in [0, pi]."""
    x, y, z, w = (float(v) for v in q)
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    angle = 2.0 * math.atan2(n, w)
    return (x / n * angle, y / n * angle, z / n * angle)


# ----------------------------------------------------------------------------- checks


def _int(cls: str, name: str, v: Any, lo: int | None = None, hi: int | None = None) -> int:
    if isinstance(v, bool) or not hasattr(v, "__index__"):
        raise ValueError(f"{cls}.{name} must be an integer, got {v!r}")
    v = int(v.__index__())
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"{cls}.{name}={v} out of range [{lo}, {hi}]")
    return v


def _float(cls: str, name: str, v: Any) -> float:
    if isinstance(v, (str, bytes)) or v is None:
        raise ValueError(f"{cls}.{name} must be a number, got {v!r}")
    try:
        return float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{cls}.{name} must be a number, got {v!r}") from None


def _str(cls: str, name: str, v: Any) -> str:
    if not isinstance(v, str):
        raise ValueError(f"{cls}.{name} must be a str, got {v!r}")
    if "\x00" in v:
        raise ValueError(f"{cls}.{name} must not contain NUL characters")
    return v


def _bool(cls: str, name: str, v: Any) -> bool:
    if not isinstance(v, bool) and type(v).__name__ != "bool_":
        raise ValueError(f"{cls}.{name} must be a bool, got {v!r}")
    return bool(v)


def _floats(cls: str, name: str, v: Any, n: int | None = None) -> tuple[float, ...]:
    if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
        raise ValueError(f"{cls}.{name} must be a sequence of numbers, got {v!r}")
    out = tuple(_float(cls, name, x) for x in v)
    if n is not None and len(out) != n:
        raise ValueError(f"{cls}.{name} must have {n} values, got {len(out)}")
    return out


def _strs(cls: str, name: str, v: Any) -> tuple[str, ...]:
    if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
        raise ValueError(f"{cls}.{name} must be a sequence of str, got {v!r}")
    return tuple(_str(cls, name, x) for x in v)


_INT32 = (-(2**31), 2**31 - 1)


def _stamp(cls: str, v: Any) -> int:
    # builtin_interfaces/Time has int32 seconds
    return _int(cls, "stamp_ns", v, _INT32[0] * _NS, _INT32[1] * _NS + _NS - 1)


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


def _header(m: Any) -> dict[str, Any]:
    return {"stamp": stamp_to_ros(m.stamp_ns), "frame_id": m.frame_id}


def _vec3(v: Sequence[float]) -> dict[str, float]:
    return {"x": v[0], "y": v[1], "z": v[2]}


def _quat(v: Sequence[float]) -> dict[str, float]:
    return {"x": v[0], "y": v[1], "z": v[2], "w": v[3]}


def _v3(o: Any) -> tuple[float, float, float]:
    return (float(o.x), float(o.y), float(o.z))


def _q4(o: Any) -> tuple[float, float, float, float]:
    return (float(o.x), float(o.y), float(o.z), float(o.w))


def _hdr(o: Any) -> tuple[int, str]:
    return stamp_from_ros(o.header.stamp), str(o.header.frame_id)


class Message:
    """Base of all record types: ``ROS_TYPE`` and the dict conversions."""

    __slots__ = ()
    ROS_TYPE: ClassVar[str] = ""

    def to_ros(self) -> dict[str, Any]:  # pragma: no cover - every subclass overrides
        raise NotImplementedError

    @classmethod
    def from_ros(cls, obj: Any) -> "Message":  # pragma: no cover
        raise NotImplementedError


# ----------------------------------------------------------------------------- standard types


@dataclass(frozen=True, slots=True)
class WrenchStamped(Message):
    """``geometry_msgs/msg/WrenchStamped``: force (N) and torque (Nm) in ``frame_id``."""

    ROS_TYPE: ClassVar[str] = "geometry_msgs/msg/WrenchStamped"
    stamp_ns: int
    frame_id: str
    force: tuple[float, float, float]
    torque: tuple[float, float, float]

    def __post_init__(self) -> None:
        c = "WrenchStamped"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        _set(self, "frame_id", _str(c, "frame_id", self.frame_id))
        _set(self, "force", _floats(c, "force", self.force, 3))
        _set(self, "torque", _floats(c, "torque", self.torque, 3))

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self), "wrench": {"force": _vec3(self.force), "torque": _vec3(self.torque)}}

    @classmethod
    def from_ros(cls, o: Any) -> "WrenchStamped":
        s, f = _hdr(o)
        return cls(s, f, _v3(o.wrench.force), _v3(o.wrench.torque))


#: the name docs/interfaces.md uses
Wrench = WrenchStamped


@dataclass(frozen=True, slots=True)
class PoseStamped(Message):
    """``geometry_msgs/msg/PoseStamped``: position (m) and orientation quaternion ``(x, y, z, w)``."""

    ROS_TYPE: ClassVar[str] = "geometry_msgs/msg/PoseStamped"
    stamp_ns: int
    frame_id: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        c = "PoseStamped"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        _set(self, "frame_id", _str(c, "frame_id", self.frame_id))
        _set(self, "position", _floats(c, "position", self.position, 3))
        _set(self, "orientation", _floats(c, "orientation", self.orientation, 4))

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self), "pose": {"position": _vec3(self.position), "orientation": _quat(self.orientation)}}

    @classmethod
    def from_ros(cls, o: Any) -> "PoseStamped":
        s, f = _hdr(o)
        return cls(s, f, _v3(o.pose.position), _q4(o.pose.orientation))


@dataclass(frozen=True, slots=True)
class TwistStamped(Message):
    """``geometry_msgs/msg/TwistStamped``: linear (m/s) and angular (rad/s) velocity."""

    ROS_TYPE: ClassVar[str] = "geometry_msgs/msg/TwistStamped"
    stamp_ns: int
    frame_id: str
    linear: tuple[float, float, float]
    angular: tuple[float, float, float]

    def __post_init__(self) -> None:
        c = "TwistStamped"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        _set(self, "frame_id", _str(c, "frame_id", self.frame_id))
        _set(self, "linear", _floats(c, "linear", self.linear, 3))
        _set(self, "angular", _floats(c, "angular", self.angular, 3))

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self), "twist": {"linear": _vec3(self.linear), "angular": _vec3(self.angular)}}

    @classmethod
    def from_ros(cls, o: Any) -> "TwistStamped":
        s, f = _hdr(o)
        return cls(s, f, _v3(o.twist.linear), _v3(o.twist.angular))


@dataclass(frozen=True, slots=True)
class JointState(Message):
    """``sensor_msgs/msg/JointState``: positions (rad), velocities (rad/s), efforts (Nm); may be empty."""

    ROS_TYPE: ClassVar[str] = "sensor_msgs/msg/JointState"
    stamp_ns: int
    frame_id: str
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...] = ()
    effort: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        c = "JointState"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        _set(self, "frame_id", _str(c, "frame_id", self.frame_id))
        _set(self, "name", _strs(c, "name", self.name))
        n = len(self.name)
        for f in ("position", "velocity", "effort"):
            vals = _floats(c, f, getattr(self, f))
            if len(vals) not in (0, n):
                raise ValueError(f"JointState.{f} must be empty or have {n} values (one per name), got {len(vals)}")
            _set(self, f, vals)

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self), "name": list(self.name), "position": list(self.position),
                "velocity": list(self.velocity), "effort": list(self.effort)}

    @classmethod
    def from_ros(cls, o: Any) -> "JointState":
        s, f = _hdr(o)
        return cls(s, f, tuple(o.name), tuple(o.position), tuple(o.velocity), tuple(o.effort))


@dataclass(frozen=True, slots=True)
class Image(Message):
    """``sensor_msgs/msg/Image``: ``data`` is ``height * step`` bytes in ``encoding``
    (``rgb8``, ``16UC1`` depth in mm, ``32FC1`` depth in m, ``mono8``/``16UC1`` labels...)."""

    ROS_TYPE: ClassVar[str] = "sensor_msgs/msg/Image"
    stamp_ns: int
    frame_id: str
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: bytes

    def __post_init__(self) -> None:
        c = "Image"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        _set(self, "frame_id", _str(c, "frame_id", self.frame_id))
        for f in ("height", "width", "step"):
            _set(self, f, _int(c, f, getattr(self, f), 0, 2**32 - 1))
        _set(self, "is_bigendian", _int(c, "is_bigendian", self.is_bigendian, 0, 1))
        _set(self, "encoding", _str(c, "encoding", self.encoding))
        d = self.data
        if isinstance(d, (bytearray, memoryview)):
            d = bytes(d)
        if not isinstance(d, bytes):
            raise ValueError(f"Image.data must be bytes, got {type(d).__name__}")
        if len(d) != self.height * self.step:
            raise ValueError(f"Image.data has {len(d)} bytes, expected height*step = {self.height * self.step}")
        _set(self, "data", d)

    @classmethod
    def from_array(cls, stamp_ns: int, frame_id: str, array: Any, encoding: str) -> "Image":
        """From a C-contiguous numpy array (H, W) or (H, W, C) in native little-endian order."""
        import numpy as np

        a = np.ascontiguousarray(array)
        if a.ndim not in (2, 3):
            raise ValueError(f"Image array must be 2-D or 3-D, got shape {a.shape}")
        h, w = a.shape[:2]
        return cls(stamp_ns, frame_id, h, w, encoding, 0, a.strides[0], a.tobytes())

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self), "height": self.height, "width": self.width, "encoding": self.encoding,
                "is_bigendian": self.is_bigendian, "step": self.step, "data": self.data}

    @classmethod
    def from_ros(cls, o: Any) -> "Image":
        s, f = _hdr(o)
        data = o.data
        data = data.tobytes() if hasattr(data, "tobytes") else bytes(data)
        return cls(s, f, int(o.height), int(o.width), str(o.encoding), int(o.is_bigendian), int(o.step), data)


@dataclass(frozen=True, slots=True)
class CameraInfo(Message):
    """``sensor_msgs/msg/CameraInfo``: intrinsics ``k`` (3x3 row-major, pixels), distortion ``d``,
    rectification ``r`` and projection ``p`` (3x4); ``roi`` is
    ``(x_offset, y_offset, height, width, do_rectify)``."""

    ROS_TYPE: ClassVar[str] = "sensor_msgs/msg/CameraInfo"
    stamp_ns: int
    frame_id: str
    height: int
    width: int
    distortion_model: str
    d: tuple[float, ...]
    k: tuple[float, ...]
    r: tuple[float, ...]
    p: tuple[float, ...]
    binning_x: int = 0
    binning_y: int = 0
    roi: tuple[int, int, int, int, bool] = (0, 0, 0, 0, False)

    def __post_init__(self) -> None:
        c = "CameraInfo"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        _set(self, "frame_id", _str(c, "frame_id", self.frame_id))
        for f in ("height", "width", "binning_x", "binning_y"):
            _set(self, f, _int(c, f, getattr(self, f), 0, 2**32 - 1))
        _set(self, "distortion_model", _str(c, "distortion_model", self.distortion_model))
        _set(self, "d", _floats(c, "d", self.d))
        _set(self, "k", _floats(c, "k", self.k, 9))
        _set(self, "r", _floats(c, "r", self.r, 9))
        _set(self, "p", _floats(c, "p", self.p, 12))
        roi = tuple(self.roi)
        if len(roi) != 5:
            raise ValueError("CameraInfo.roi must be (x_offset, y_offset, height, width, do_rectify)")
        _set(self, "roi", tuple(_int(c, "roi", v, 0, 2**32 - 1) for v in roi[:4]) + (_bool(c, "roi", roi[4]),))

    def to_ros(self) -> dict[str, Any]:
        x, y, h, w, rect = self.roi
        return {"header": _header(self), "height": self.height, "width": self.width,
                "distortion_model": self.distortion_model, "d": list(self.d), "k": list(self.k),
                "r": list(self.r), "p": list(self.p), "binning_x": self.binning_x, "binning_y": self.binning_y,
                "roi": {"x_offset": x, "y_offset": y, "height": h, "width": w, "do_rectify": rect}}

    @classmethod
    def from_ros(cls, o: Any) -> "CameraInfo":
        s, f = _hdr(o)
        roi = o.roi
        return cls(s, f, int(o.height), int(o.width), str(o.distortion_model), tuple(o.d), tuple(o.k),
                   tuple(o.r), tuple(o.p), int(o.binning_x), int(o.binning_y),
                   (int(roi.x_offset), int(roi.y_offset), int(roi.height), int(roi.width), bool(roi.do_rectify)))


#: ``sensor_msgs/PointField`` datatype codes -> numpy little-endian type
_PF_NUMPY: dict[int, str] = {1: "i1", 2: "u1", 3: "<i2", 4: "<u2", 5: "<i4", 6: "<u4", 7: "<f4", 8: "<f8"}
_PF_CODE: dict[str, int] = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}
_PF_SIZE: dict[int, int] = {1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, 7: 4, 8: 8}


@dataclass(frozen=True, slots=True)
class PointField(Message):
    """``sensor_msgs/msg/PointField``: one named channel of a :class:`PointCloud2` point, ``count``
    values of ``datatype`` (``INT8`` .. ``FLOAT64``) at byte ``offset`` of the point."""

    ROS_TYPE: ClassVar[str] = "sensor_msgs/msg/PointField"
    INT8: ClassVar[int] = 1
    UINT8: ClassVar[int] = 2
    INT16: ClassVar[int] = 3
    UINT16: ClassVar[int] = 4
    INT32: ClassVar[int] = 5
    UINT32: ClassVar[int] = 6
    FLOAT32: ClassVar[int] = 7
    FLOAT64: ClassVar[int] = 8
    name: str
    offset: int
    datatype: int
    count: int = 1

    def __post_init__(self) -> None:
        c = "PointField"
        _set(self, "name", _str(c, "name", self.name))
        _set(self, "offset", _int(c, "offset", self.offset, 0, 2**32 - 1))
        _set(self, "datatype", _int(c, "datatype", self.datatype, 1, 8))
        _set(self, "count", _int(c, "count", self.count, 1, 2**32 - 1))

    @property
    def nbytes(self) -> int:
        """Bytes the field takes in a point (``count`` values)."""
        return _PF_SIZE[self.datatype] * self.count

    def to_ros(self) -> dict[str, Any]:
        return {"name": self.name, "offset": self.offset, "datatype": self.datatype, "count": self.count}

    @classmethod
    def from_ros(cls, o: Any) -> "PointField":
        return cls(str(o.name), int(o.offset), int(o.datatype), int(o.count))


@dataclass(frozen=True, slots=True)
class PointCloud2(Message):
    """``sensor_msgs/msg/PointCloud2``: ``height * width`` points of ``point_step`` bytes each
    (rows of ``row_step`` bytes), laid out by ``fields``; positions ``x, y, z`` in metres in
    ``frame_id``.

    :meth:`from_structured` builds one from a numpy structured array in one copy (the array's
    bytes are the point data: no loop over points) and :meth:`to_structured` reads the data back
    as such an array (a zero-copy view).  Only little-endian data is written
    (``is_bigendian`` False); reading accepts either byte order.
    """

    ROS_TYPE: ClassVar[str] = "sensor_msgs/msg/PointCloud2"
    stamp_ns: int
    frame_id: str
    height: int
    width: int
    fields: tuple[PointField, ...]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: bytes
    is_dense: bool = True

    def __post_init__(self) -> None:
        c = "PointCloud2"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        _set(self, "frame_id", _str(c, "frame_id", self.frame_id))
        for f in ("height", "width", "point_step", "row_step"):
            _set(self, f, _int(c, f, getattr(self, f), 0, 2**32 - 1))
        fs = tuple(self.fields)
        if not all(isinstance(x, PointField) for x in fs):
            raise ValueError("PointCloud2.fields must hold PointField objects")
        names = [x.name for x in fs]
        if len(set(names)) != len(names):
            raise ValueError(f"PointCloud2.fields has a repeated name: {names}")
        for x in fs:
            if x.offset + x.nbytes > self.point_step:
                raise ValueError(f"PointCloud2 field {x.name!r} (offset {x.offset}, {x.nbytes} bytes) runs past "
                                 f"point_step {self.point_step}")
        _set(self, "fields", fs)
        _set(self, "is_bigendian", _bool(c, "is_bigendian", self.is_bigendian))
        _set(self, "is_dense", _bool(c, "is_dense", self.is_dense))
        if self.row_step < self.width * self.point_step:
            raise ValueError(f"PointCloud2.row_step {self.row_step} < width * point_step "
                             f"{self.width * self.point_step}")
        d = self.data
        if isinstance(d, (bytearray, memoryview)):
            d = bytes(d)
        if not isinstance(d, bytes):
            raise ValueError(f"PointCloud2.data must be bytes, got {type(d).__name__}")
        if len(d) != self.height * self.row_step:
            raise ValueError(f"PointCloud2.data has {len(d)} bytes, expected height*row_step = "
                             f"{self.height * self.row_step}")
        _set(self, "data", d)

    @classmethod
    def from_structured(cls, stamp_ns: int, frame_id: str, points: Any, *, is_dense: bool = True) -> "PointCloud2":
        """An unordered cloud (``height`` 1) from a 1-D numpy structured array, one element per point.

        Every field of the array's dtype becomes a :class:`PointField` at its byte offset (a
        sub-array field ``(t, (n,))`` becomes ``count = n``); the dtype's ``itemsize`` is
        ``point_step``, so padding in the dtype is kept. Field types: int8..uint32, float32,
        float64 (the PointField datatypes). Big-endian arrays are converted.
        """
        import numpy as np

        a = np.asarray(points)
        if a.dtype.names is None or a.ndim != 1:
            raise ValueError(f"PointCloud2.from_structured takes a 1-D structured array, got dtype {a.dtype} "
                             f"shape {a.shape}")
        dt = a.dtype
        fields = []
        le = []
        for name in dt.names:
            ft, off = dt.fields[name][:2]
            base, shape = (ft.subdtype if ft.subdtype is not None else (ft, ()))
            code = _PF_CODE.get(f"{base.kind}{base.itemsize}")
            if code is None or len(shape) > 1:
                raise ValueError(f"PointCloud2 field {name!r}: type {ft} is not a PointField datatype "
                                 "(int8..uint32, float32, float64, or a 1-D array of one)")
            n = int(shape[0]) if shape else 1
            fields.append(PointField(name, int(off), code, n))
            b = np.dtype(_PF_NUMPY[code])
            le.append((name, (b, shape) if shape else b, int(off)))
        want = np.dtype({"names": [x[0] for x in le], "formats": [x[1] for x in le],
                         "offsets": [x[2] for x in le], "itemsize": dt.itemsize})
        if dt == want and sum(dt.fields[n][0].itemsize for n in dt.names) == dt.itemsize:
            data = np.ascontiguousarray(a).tobytes()  # no gaps, little endian: the bytes as they are
        else:
            # padding bytes zeroed (never whatever memory held) and each field in little-endian order:
            # one vectorised copy per field
            out = np.zeros(a.shape[0], dtype=want)
            for name in dt.names:
                out[name] = a[name]
            data = out.tobytes()
        return cls(stamp_ns, frame_id, 1, int(a.shape[0]), tuple(fields), False, dt.itemsize,
                   dt.itemsize * int(a.shape[0]), data, is_dense)

    def numpy_dtype(self) -> Any:
        """The numpy structured dtype of one point (fields at their offsets, ``itemsize`` = ``point_step``)."""
        import numpy as np

        order = ">" if self.is_bigendian else "<"
        formats = []
        for f in self.fields:
            b = np.dtype(_PF_NUMPY[f.datatype]).newbyteorder(order) if f.datatype > 2 else np.dtype(_PF_NUMPY[f.datatype])
            formats.append((b, (f.count,)) if f.count > 1 else b)
        return np.dtype({"names": [f.name for f in self.fields], "formats": formats,
                         "offsets": [f.offset for f in self.fields], "itemsize": self.point_step})

    def to_structured(self) -> Any:
        """The points as a read-only 1-D numpy structured array (``height * width`` points, row-major)."""
        import numpy as np

        dt = self.numpy_dtype()
        n = self.height * self.width
        if self.row_step == self.width * self.point_step:
            return np.frombuffer(self.data, dtype=dt, count=n)
        rows = np.ndarray((self.height, self.width), dt, self.data, 0, (self.row_step, self.point_step))
        return rows.reshape(-1)

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self), "height": self.height, "width": self.width,
                "fields": [f.to_ros() for f in self.fields], "is_bigendian": self.is_bigendian,
                "point_step": self.point_step, "row_step": self.row_step, "data": self.data,
                "is_dense": self.is_dense}

    @classmethod
    def from_ros(cls, o: Any) -> "PointCloud2":
        s, f = _hdr(o)
        data = o.data
        data = data.tobytes() if hasattr(data, "tobytes") else bytes(data)
        return cls(s, f, int(o.height), int(o.width), tuple(PointField.from_ros(x) for x in o.fields),
                   bool(o.is_bigendian), int(o.point_step), int(o.row_step), data, bool(o.is_dense))


@dataclass(frozen=True, slots=True)
class TransformStamped(Message):
    """``geometry_msgs/msg/TransformStamped``: pose of ``child_frame_id`` in ``frame_id``
    (translation m, rotation quaternion ``(x, y, z, w)``)."""

    ROS_TYPE: ClassVar[str] = "geometry_msgs/msg/TransformStamped"
    stamp_ns: int
    frame_id: str
    child_frame_id: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        c = "TransformStamped"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        _set(self, "frame_id", _str(c, "frame_id", self.frame_id))
        _set(self, "child_frame_id", _str(c, "child_frame_id", self.child_frame_id))
        _set(self, "translation", _floats(c, "translation", self.translation, 3))
        _set(self, "rotation", _floats(c, "rotation", self.rotation, 4))

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self), "child_frame_id": self.child_frame_id,
                "transform": {"translation": _vec3(self.translation), "rotation": _quat(self.rotation)}}

    @classmethod
    def from_ros(cls, o: Any) -> "TransformStamped":
        s, f = _hdr(o)
        return cls(s, f, str(o.child_frame_id), _v3(o.transform.translation), _q4(o.transform.rotation))


@dataclass(frozen=True, slots=True)
class TFMessage(Message):
    """``tf2_msgs/msg/TFMessage``: a batch of transforms (topic ``/tf``)."""

    ROS_TYPE: ClassVar[str] = "tf2_msgs/msg/TFMessage"
    transforms: tuple[TransformStamped, ...]

    def __post_init__(self) -> None:
        t = tuple(self.transforms)
        if not all(isinstance(x, TransformStamped) for x in t):
            raise ValueError("TFMessage.transforms must hold TransformStamped objects")
        _set(self, "transforms", t)

    def to_ros(self) -> dict[str, Any]:
        return {"transforms": [t.to_ros() for t in self.transforms]}

    @classmethod
    def from_ros(cls, o: Any) -> "TFMessage":
        return cls(tuple(TransformStamped.from_ros(t) for t in o.transforms))


# ----------------------------------------------------------------------------- feelit_msgs


@dataclass(frozen=True, slots=True)
class ProbeEvent(Message):
    """``feelit_msgs/msg/ProbeEvent``: a phase ``event`` (enter/exit/abort/info) of probe ``probe_id``."""

    ROS_TYPE: ClassVar[str] = "feelit_msgs/msg/ProbeEvent"
    stamp_ns: int
    probe_id: int
    phase: str
    event: str
    detail: str = ""
    frame_id: str = "base"

    def __post_init__(self) -> None:
        c = "ProbeEvent"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        _set(self, "probe_id", _int(c, "probe_id", self.probe_id, 0, 2**32 - 1))
        for f in ("phase", "event", "detail", "frame_id"):
            _set(self, f, _str(c, f, getattr(self, f)))

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self), "probe_id": self.probe_id, "phase": self.phase, "event": self.event,
                "detail": self.detail}

    @classmethod
    def from_ros(cls, o: Any) -> "ProbeEvent":
        s, f = _hdr(o)
        return cls(s, int(o.probe_id), str(o.phase), str(o.event), str(o.detail), f)


@dataclass(frozen=True, slots=True)
class FrictionSample(Message):
    """``feelit_msgs/msg/FrictionSample``: normal/tangential force (N), ``mu``, slip speed (m/s)."""

    ROS_TYPE: ClassVar[str] = "feelit_msgs/msg/FrictionSample"
    stamp_ns: int
    probe_id: int
    normal_force_n: float
    tangential_force_n: float
    mu: float
    slip_speed_m_s: float
    phase: str
    frame_id: str = "base"

    def __post_init__(self) -> None:
        c = "FrictionSample"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        _set(self, "probe_id", _int(c, "probe_id", self.probe_id, 0, 2**32 - 1))
        for f in ("normal_force_n", "tangential_force_n", "mu", "slip_speed_m_s"):
            _set(self, f, _float(c, f, getattr(self, f)))
        _set(self, "phase", _str(c, "phase", self.phase))
        _set(self, "frame_id", _str(c, "frame_id", self.frame_id))

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self), "probe_id": self.probe_id, "normal_force_n": self.normal_force_n,
                "tangential_force_n": self.tangential_force_n, "mu": self.mu,
                "slip_speed_m_s": self.slip_speed_m_s, "phase": self.phase}

    @classmethod
    def from_ros(cls, o: Any) -> "FrictionSample":
        s, f = _hdr(o)
        return cls(s, int(o.probe_id), float(o.normal_force_n), float(o.tangential_force_n), float(o.mu),
                   float(o.slip_speed_m_s), str(o.phase), f)


@dataclass(frozen=True, slots=True)
class ProbeResult(Message):
    """``feelit_msgs/msg/ProbeResult``: static/kinetic friction coefficients with sd, sample count,
    quality flags and reasons, and the measurement handed to the estimator
    (``measurement_kind``, ``measurement_value``, ``measurement_sd``).  ``contact_point_m`` in the base frame."""

    ROS_TYPE: ClassVar[str] = "feelit_msgs/msg/ProbeResult"
    stamp_ns: int
    probe_id: int
    region_id: str
    contact_point_m: tuple[float, float, float]
    mu_static: float
    mu_static_sd: float
    mu_kinetic: float
    mu_kinetic_sd: float
    n_samples: int
    normal_force_n: float
    slide_speed_m_s: float
    quality_flags: int
    quality_reasons: tuple[str, ...]
    accepted: bool
    measurement_kind: str
    measurement_value: float
    measurement_sd: float
    frame_id: str = "base"
    #: samples in the stick ramp (static fit) and in steady sliding (kinetic estimate); 0 in logs
    #: written before these fields existed
    n_stick: int = 0
    n_kinetic: int = 0
    mu_kinetic_se: float = math.nan  #: standard error of the kinetic estimate

    _FLOATS: ClassVar[tuple[str, ...]] = ("mu_static", "mu_static_sd", "mu_kinetic", "mu_kinetic_sd",
                                          "normal_force_n", "slide_speed_m_s", "measurement_value",
                                          "measurement_sd", "mu_kinetic_se")

    def __post_init__(self) -> None:
        c = "ProbeResult"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        _set(self, "probe_id", _int(c, "probe_id", self.probe_id, 0, 2**32 - 1))
        _set(self, "region_id", _str(c, "region_id", self.region_id))
        _set(self, "contact_point_m", _floats(c, "contact_point_m", self.contact_point_m, 3))
        for f in self._FLOATS:
            _set(self, f, _float(c, f, getattr(self, f)))
        for f in ("n_samples", "n_stick", "n_kinetic"):
            _set(self, f, _int(c, f, getattr(self, f), 0, 2**32 - 1))
        _set(self, "quality_flags", _int(c, "quality_flags", self.quality_flags, 0, 2**32 - 1))
        _set(self, "quality_reasons", _strs(c, "quality_reasons", self.quality_reasons))
        _set(self, "accepted", _bool(c, "accepted", self.accepted))
        _set(self, "measurement_kind", _str(c, "measurement_kind", self.measurement_kind))
        _set(self, "frame_id", _str(c, "frame_id", self.frame_id))

    def to_ros(self) -> dict[str, Any]:
        d: dict[str, Any] = {"header": _header(self), "probe_id": self.probe_id, "region_id": self.region_id,
                             "contact_point": _vec3(self.contact_point_m)}
        for f in self._FLOATS:
            d[f] = getattr(self, f)
        d.update(n_samples=self.n_samples, n_stick=self.n_stick, n_kinetic=self.n_kinetic,
                 quality_flags=self.quality_flags,
                 quality_reasons=list(self.quality_reasons), accepted=self.accepted,
                 measurement_kind=self.measurement_kind)
        return d

    @classmethod
    def from_ros(cls, o: Any) -> "ProbeResult":
        s, f = _hdr(o)
        return cls(s, int(o.probe_id), str(o.region_id), _v3(o.contact_point), float(o.mu_static),
                   float(o.mu_static_sd), float(o.mu_kinetic), float(o.mu_kinetic_sd), int(o.n_samples),
                   float(o.normal_force_n), float(o.slide_speed_m_s), int(o.quality_flags),
                   tuple(o.quality_reasons), bool(o.accepted), str(o.measurement_kind),
                   float(o.measurement_value), float(o.measurement_sd), f,
                   # absent from logs written before these fields existed
                   int(getattr(o, "n_stick", 0)), int(getattr(o, "n_kinetic", 0)),
                   float(getattr(o, "mu_kinetic_se", math.nan)))


@dataclass(frozen=True, slots=True)
class RegionBeliefMsg(Message):
    """``feelit_msgs/msg/RegionBelief``: class probabilities and property mean/sd of one region."""

    ROS_TYPE: ClassVar[str] = "feelit_msgs/msg/RegionBelief"
    stamp_ns: int
    region_id: str
    model_name: str
    class_names: tuple[str, ...]
    probabilities: tuple[float, ...]
    property_names: tuple[str, ...]
    property_mean: tuple[float, ...]
    property_sd: tuple[float, ...]
    log_evidence: float
    n_observations: int
    frame_id: str = "map"
    prior_alpha: tuple[float, ...] = ()
    measurements: tuple[float, ...] = ()
    probe_ids: tuple[int, ...] = ()
    threshold: float = 0.0
    prob_below: float = 0.0
    kappa0: float = 0.0
    strength: float = 0.0
    vision_model: str = ""
    n_voxels: int = 0

    def __post_init__(self) -> None:
        c = "RegionBeliefMsg"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        for f in ("region_id", "model_name", "frame_id"):
            _set(self, f, _str(c, f, getattr(self, f)))
        _set(self, "class_names", _strs(c, "class_names", self.class_names))
        _set(self, "probabilities", _floats(c, "probabilities", self.probabilities, len(self.class_names)))
        _set(self, "property_names", _strs(c, "property_names", self.property_names))
        n = len(self.property_names)
        _set(self, "property_mean", _floats(c, "property_mean", self.property_mean, n))
        _set(self, "property_sd", _floats(c, "property_sd", self.property_sd, n))
        _set(self, "log_evidence", _float(c, "log_evidence", self.log_evidence))
        _set(self, "n_observations", _int(c, "n_observations", self.n_observations, 0, 2**32 - 1))
        _set(self, "prior_alpha", _floats(c, "prior_alpha", self.prior_alpha))
        _set(self, "measurements", _floats(c, "measurements", self.measurements))
        _set(self, "probe_ids", tuple(_int(c, "probe_ids", v, 0, 2**32 - 1) for v in self.probe_ids))
        for f in ("threshold", "prob_below", "kappa0", "strength"):
            _set(self, f, _float(c, f, getattr(self, f)))
        _set(self, "vision_model", _str(c, "vision_model", self.vision_model))
        _set(self, "n_voxels", _int(c, "n_voxels", self.n_voxels, 0, 2**32 - 1))

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self), "region_id": self.region_id, "model_name": self.model_name,
                "class_names": list(self.class_names), "probabilities": list(self.probabilities),
                "property_names": list(self.property_names), "property_mean": list(self.property_mean),
                "property_sd": list(self.property_sd), "log_evidence": self.log_evidence,
                "n_observations": self.n_observations, "prior_alpha": list(self.prior_alpha),
                "measurements": list(self.measurements), "probe_ids": list(self.probe_ids),
                "threshold": self.threshold, "prob_below": self.prob_below, "kappa0": self.kappa0,
                "strength": self.strength, "vision_model": self.vision_model, "n_voxels": self.n_voxels}

    @classmethod
    def from_ros(cls, o: Any) -> "RegionBeliefMsg":
        s, f = _hdr(o)
        return cls(s, str(o.region_id), str(o.model_name), tuple(o.class_names), tuple(o.probabilities),
                   tuple(o.property_names), tuple(o.property_mean), tuple(o.property_sd),
                   float(o.log_evidence), int(o.n_observations), f, tuple(float(v) for v in o.prior_alpha),
                   tuple(float(v) for v in o.measurements), tuple(int(v) for v in o.probe_ids), float(o.threshold),
                   float(o.prob_below), float(o.kappa0), float(o.strength), str(o.vision_model), int(o.n_voxels))


@dataclass(frozen=True, slots=True)
class WrenchStatusMsg(Message):
    """``feelit_msgs/msg/WrenchStatus``: status bits and device counter of one non-OK wrench sample."""

    ROS_TYPE: ClassVar[str] = "feelit_msgs/msg/WrenchStatus"
    stamp_ns: int
    frame_id: str
    seq: int
    status: int
    device_counter: int | None

    def __post_init__(self) -> None:
        c = "WrenchStatusMsg"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        _set(self, "frame_id", _str(c, "frame_id", self.frame_id))
        _set(self, "seq", _int(c, "seq", self.seq, 0, 2**64 - 1))
        _set(self, "status", _int(c, "status", self.status, 0, 2**32 - 1))
        if self.device_counter is not None:
            _set(self, "device_counter", _int(c, "device_counter", self.device_counter, -(2**63), 2**63 - 1))

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self), "seq": self.seq, "status": self.status,
                "has_device_counter": self.device_counter is not None,
                "device_counter": 0 if self.device_counter is None else self.device_counter}

    @classmethod
    def from_ros(cls, o: Any) -> "WrenchStatusMsg":
        s, f = _hdr(o)
        return cls(s, f, int(o.seq), int(o.status), int(o.device_counter) if o.has_device_counter else None)


@dataclass(frozen=True, slots=True)
class ArmStatus(Message):
    """``feelit_msgs/msg/ArmStatus``: robot/safety mode and program state from arm sample ``seq`` on."""

    ROS_TYPE: ClassVar[str] = "feelit_msgs/msg/ArmStatus"
    stamp_ns: int
    frame_id: str
    seq: int
    robot_mode: int
    safety_mode: int
    program_running: bool | None

    def __post_init__(self) -> None:
        c = "ArmStatus"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        _set(self, "frame_id", _str(c, "frame_id", self.frame_id))
        _set(self, "seq", _int(c, "seq", self.seq, 0, 2**64 - 1))
        _set(self, "robot_mode", _int(c, "robot_mode", self.robot_mode, -128, 127))
        _set(self, "safety_mode", _int(c, "safety_mode", self.safety_mode, -128, 127))
        if self.program_running is not None:
            _set(self, "program_running", _bool(c, "program_running", self.program_running))

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self), "seq": self.seq, "robot_mode": self.robot_mode,
                "safety_mode": self.safety_mode, "program_running_known": self.program_running is not None,
                "program_running": bool(self.program_running)}

    @classmethod
    def from_ros(cls, o: Any) -> "ArmStatus":
        s, f = _hdr(o)
        return cls(s, f, int(o.seq), int(o.robot_mode), int(o.safety_mode),
                   bool(o.program_running) if o.program_running_known else None)


@dataclass(frozen=True, slots=True)
class MapTouchMsg(Message):
    """``feelit_msgs/msg/MapTouch``: one touch of the semantic map, next to its touched voxels'
    :class:`PointCloud2` (same stamp): the measurement, the map's belief model and prior parameters,
    and the distinct touch histories the cloud's ``history`` field indexes (with their probes;
    ``-1`` for a touch not from this session); ``posterior_sha256`` digests the float64 posterior
    the cloud's float32 fields were rounded from."""

    ROS_TYPE: ClassVar[str] = "feelit_msgs/msg/MapTouch"
    stamp_ns: int
    region_id: str
    probe_id: int
    measurement: float
    model: str
    kappa0: float
    strength: float
    alpha_init: float
    vision_model: str
    threshold: float
    voxel_size_m: float
    class_names: tuple[str, ...]
    n_voxels: int
    history_lengths: tuple[int, ...]
    history_measurements: tuple[float, ...]
    history_probe_ids: tuple[int, ...]
    posterior_sha256: str = ""
    frame_id: str = "map"

    _FLOATS: ClassVar[tuple[str, ...]] = ("measurement", "kappa0", "strength", "alpha_init", "threshold",
                                          "voxel_size_m")

    def __post_init__(self) -> None:
        c = "MapTouchMsg"
        _set(self, "stamp_ns", _stamp(c, self.stamp_ns))
        for f in ("region_id", "model", "vision_model", "posterior_sha256", "frame_id"):
            _set(self, f, _str(c, f, getattr(self, f)))
        _set(self, "probe_id", _int(c, "probe_id", self.probe_id, 0, 2**32 - 1))
        for f in self._FLOATS:
            _set(self, f, _float(c, f, getattr(self, f)))
        _set(self, "class_names", _strs(c, "class_names", self.class_names))
        _set(self, "n_voxels", _int(c, "n_voxels", self.n_voxels, 0, 2**32 - 1))
        _set(self, "history_lengths", tuple(_int(c, "history_lengths", v, 0, 2**32 - 1)
                                            for v in self.history_lengths))
        _set(self, "history_measurements", _floats(c, "history_measurements", self.history_measurements,
                                                   sum(self.history_lengths)))
        ids = tuple(_int(c, "history_probe_ids", v, -1, 2**32 - 1) for v in self.history_probe_ids)
        if len(ids) != len(self.history_measurements):
            raise ValueError(f"MapTouchMsg.history_probe_ids must have one id per measurement "
                             f"({len(self.history_measurements)}), got {len(ids)}")
        _set(self, "history_probe_ids", ids)

    def histories(self) -> list[tuple[tuple[float, ...], tuple[int, ...]]]:
        """The histories as ``[(measurements, probe ids), ...]`` in index order."""
        out, i = [], 0
        for n in self.history_lengths:
            out.append((self.history_measurements[i:i + n], self.history_probe_ids[i:i + n]))
            i += n
        return out

    def to_ros(self) -> dict[str, Any]:
        d: dict[str, Any] = {"header": _header(self), "region_id": self.region_id, "probe_id": self.probe_id,
                             "model": self.model, "vision_model": self.vision_model,
                             "class_names": list(self.class_names), "n_voxels": self.n_voxels,
                             "history_lengths": list(self.history_lengths),
                             "history_measurements": list(self.history_measurements),
                             "history_probe_ids": list(self.history_probe_ids),
                             "posterior_sha256": self.posterior_sha256}
        for f in self._FLOATS:
            d[f] = getattr(self, f)
        return d

    @classmethod
    def from_ros(cls, o: Any) -> "MapTouchMsg":
        s, f = _hdr(o)
        return cls(s, str(o.region_id), int(o.probe_id), float(o.measurement), str(o.model), float(o.kappa0),
                   float(o.strength), float(o.alpha_init), str(o.vision_model), float(o.threshold),
                   float(o.voxel_size_m), tuple(o.class_names), int(o.n_voxels),
                   tuple(int(v) for v in o.history_lengths), tuple(float(v) for v in o.history_measurements),
                   tuple(int(v) for v in o.history_probe_ids), str(getattr(o, "posterior_sha256", "")), f)


#: every record class, by ROS type name
MESSAGE_TYPES: dict[str, type[Message]] = {
    c.ROS_TYPE: c
    for c in (WrenchStamped, PoseStamped, TwistStamped, JointState, Image, CameraInfo, TransformStamped,
              TFMessage, ProbeEvent, FrictionSample, ProbeResult, RegionBeliefMsg, WrenchStatusMsg, ArmStatus,
              PointCloud2, MapTouchMsg)
}


def message_class(ros_type: str) -> type[Message] | None:
    """The record class for ``pkg/msg/Type`` (``pkg/Type`` accepted), or None if unknown."""
    if ros_type.count("/") == 1:
        ros_type = ros_type.replace("/", "/msg/", 1)
    return MESSAGE_TYPES.get(ros_type)


def field_names(cls: type) -> list[str]:
    return [f.name for f in dc_fields(cls)]

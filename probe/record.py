"""The probe's log record: the one owner of what a probe writes to the session log and reads back.

Topics written by the probing session (every name here, nowhere else):

============================  ===============================  ======================================
topic                         type                             what
============================  ===============================  ======================================
``/probe/events``             ``feelit_msgs/ProbeEvent``       every phase enter/exit, aborts
``/probe/friction``           ``feelit_msgs/FrictionSample``   Fn, Ft, mu, slip speed of each sample
                                                               of the drag (stamped with its wrench
                                                               sample's host time, also its MCAP
                                                               publish time; written after the drag)
``/probe/result``             ``feelit_msgs/ProbeResult``      one per finished probe
``/estimator/belief``         ``feelit_msgs/RegionBelief``     the estimator's answer after a touch
``/map/touched_voxels``       ``sensor_msgs/PointCloud2``      the touched voxels' beliefs
``/map/touch``                ``feelit_msgs/MapTouch``         what the map touch used
============================  ===============================  ======================================

And one metadata record per probe, ``feelit.probe.<id>`` (MCAP metadata is a string map):
``config_json`` (the probe config, :meth:`ProbeConfig.to_json`), ``target_json``, ``force``,
``aborted``, ``wrench_topic``, ``arm_prefix``, the loop statistics and, for a probe that
finished its motion, ``window_ns``, ``tare_windows_ns``, ``drag_window_ns`` (host ns) and
``wrench_seq`` / ``arm_seq``: the drivers' sequence numbers of the first and last sample of
each stream that the live extraction used. Replay selects exactly those samples (host time,
the MCAP publish time, inside the window *and* sequence number inside the range), so two back-to-back probes whose
windows share an instant never share a sample. Records written before sequence ranges were
logged (record format 1) are selected by their window alone, which is what the live probe
used whenever consecutive probes do not share a clock instant (every real or mock-cell
session; only a frozen simulated clock does that).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Mapping, Protocol

import numpy as np

from logs import fastcdr
from logs.messages import FrictionSample
from logs.messages import ProbeResult as ProbeResultMsg

from .config import ProbeConfig, Target
from .friction import FrictionResult, Phase, ProbeData

__all__ = [
    "EVENTS_TOPIC", "RESULT_TOPIC", "FRICTION_TOPIC", "BELIEF_TOPIC", "MAP_CLOUD_TOPIC", "MAP_TOUCH_TOPIC",
    "WRENCH_TOPIC", "ARM_PREFIX", "METADATA_PREFIX", "RECORD_FORMAT", "ProbeRecord", "RecordWriter",
    "probe_metadata", "result_message", "friction_samples", "read_probe_record", "logged_probe_ids",
    "probe_data_from_log", "friction_sample_arrays", "PHASE_LABELS", "LabelledMeasurement", "labelled_measurements",
    "decoded",
]

EVENTS_TOPIC = "/probe/events"
RESULT_TOPIC = "/probe/result"
FRICTION_TOPIC = "/probe/friction"
#: the estimator's answer for the touched region after each accepted touch
BELIEF_TOPIC = "/estimator/belief"
#: the touched voxels (``sensor_msgs/PointCloud2``, frame ``map``) after a map touch
MAP_CLOUD_TOPIC = "/map/touched_voxels"
#: what the map touch used (``feelit_msgs/MapTouch``): same stamp as the cloud and the belief
MAP_TOUCH_TOPIC = "/map/touch"
#: the raw F/T stream and the arm state topic prefix the routine logs by default
WRENCH_TOPIC = "/ft/wrench"
ARM_PREFIX = "/arm"
#: metadata record ``feelit.probe.<id>``: everything the replay needs besides the streams
METADATA_PREFIX = "feelit.probe."
#: 2: sequence ranges (``wrench_seq``, ``arm_seq``) of the samples used; 1 (no ``record_format`` key): windows only
RECORD_FORMAT = 2
_SEQ_MOD = 1 << 32  # the MCAP sequence field is uint32: the driver's seq modulo 2**32

#: Phase code -> the label a FrictionSample carries (``Phase(code).name.lower()``)
PHASE_LABELS = np.array([Phase(i).name.lower() for i in range(max(Phase) + 1)])
#: FrictionSample float fields, in message order
_SAMPLE_FLOATS = ("normal_force_n", "tangential_force_n", "mu", "slip_speed_m_s")


class RecordWriter(Protocol):
    """The part of :class:`logs.SessionLog` the probe record is written through."""

    def write(self, topic: str, msg: Any, log_time_ns: int) -> Any: ...

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None: ...


@dataclass(frozen=True)
class ProbeRecord:
    """One probe's metadata record, parsed. Windows in host ns; ``None`` for a probe that
    aborted before its motion finished (no windows, nothing to recompute)."""

    probe_id: int
    config: ProbeConfig
    target: Target
    force: bool
    aborted: str
    wrench_topic: str
    arm_prefix: str
    window_ns: tuple[int, int] | None
    tare_windows_ns: tuple[tuple[int, int], ...] | None
    drag_window_ns: tuple[int, int] | None
    wrench_seq: tuple[int, int] | None
    arm_seq: tuple[int, int] | None
    record_format: int

    @property
    def complete(self) -> bool:
        """True when the record holds the windows a replay recomputes from."""
        return self.window_ns is not None and self.tare_windows_ns is not None and self.drag_window_ns is not None


def _target_json(t: Target) -> str:
    d = {"point_m": list(t.point_m), "normal": list(t.normal), "region_id": t.region_id}
    if t.label:
        d["label"] = t.label
    return json.dumps(d)


def probe_metadata(probe_id: int, config: ProbeConfig, target: Target, *, force: bool, aborted: str,
                   data: ProbeData | None, wrench_topic: str = WRENCH_TOPIC,
                   loop: tuple[Any, ...] | None = None) -> dict[str, str]:
    """The ``feelit.probe.<id>`` metadata of one probe (``loop``: ticks, late ticks, longest, median and
    99th-percentile gap between monitor ticks in ms, then optionally each thread's share of a core
    in % and where the gaps' time went in ms, see ``probe.realtime.GapCauses``)."""
    meta: dict[str, str] = {
        "record_format": str(RECORD_FORMAT),
        "wrench_topic": wrench_topic,
        "arm_prefix": ARM_PREFIX,
        "config_json": config.to_json(),
        "target_json": _target_json(target),
        "force": "true" if force else "false",
        "aborted": aborted,
    }
    if loop is not None:
        meta.update(loop_ticks=str(loop[0]), loop_late_ticks=str(loop[1]), loop_max_gap_ms=f"{loop[2]:.3f}",
                    loop_p50_gap_ms=f"{loop[3]:.3f}", loop_p99_gap_ms=f"{loop[4]:.3f}")
        if loop[5:]:
            meta["loop_thread_cpu_pct"] = json.dumps(loop[5])
        if loop[6:] and loop[6]:
            meta["loop_gap_causes_ms"] = json.dumps(loop[6])
    if data is not None:
        meta.update(window_ns=json.dumps(list(data.window_ns)),
                    tare_windows_ns=json.dumps([list(w) for w in data.tare_windows_ns]),
                    drag_window_ns=json.dumps(list(data.drag_window_ns)))
        if data.wrench_seq is not None:
            meta["wrench_seq"] = json.dumps(list(data.wrench_seq))
        if data.arm_seq is not None:
            meta["arm_seq"] = json.dumps(list(data.arm_seq))
    return meta


def result_message(probe_id: int, target: Target, f: FrictionResult, stamp_ns: int) -> ProbeResultMsg:
    """The ``feelit_msgs/ProbeResult`` record of a probe's friction result."""
    val = f.mu_static if f.measurement_kind == "static" else f.mu_kinetic
    return ProbeResultMsg(
        stamp_ns=stamp_ns, probe_id=probe_id, region_id=target.region_id,
        contact_point_m=f.contact_point_m, mu_static=f.mu_static, mu_static_sd=f.mu_static_sd,
        mu_kinetic=f.mu_kinetic, mu_kinetic_sd=f.mu_kinetic_sd, n_samples=f.n_samples,
        normal_force_n=f.normal_force_n, slide_speed_m_s=f.slide_speed_m_s, quality_flags=int(f.flags),
        quality_reasons=f.reasons, accepted=f.measurement is not None, measurement_kind=f.measurement_kind,
        measurement_value=val, measurement_sd=f.measurement_sd, n_stick=f.n_stick, n_kinetic=f.n_kinetic,
        mu_kinetic_se=f.mu_kinetic_se)


def friction_samples(f: FrictionResult) -> dict[str, np.ndarray]:
    """The ``/probe/friction`` trace of a result, as arrays: every sample whose phase is not
    OUTSIDE (``stamp_ns`` int64; Fn, Ft [N], mu, slip speed [m/s] float64; ``phase`` labels)."""
    sel = np.flatnonzero(f.phase != Phase.OUTSIDE)
    return {"stamp_ns": np.asarray(f.t_ns, np.int64)[sel], "normal_force_n": np.asarray(f.fn_n, np.float64)[sel],
            "tangential_force_n": np.asarray(f.ft_n, np.float64)[sel], "mu": np.asarray(f.mu, np.float64)[sel],
            "slip_speed_m_s": np.asarray(f.speed_m_s, np.float64)[sel],
            "phase": PHASE_LABELS[np.asarray(f.phase, np.int64)[sel]]}


def write_friction_samples(log: RecordWriter, probe_id: int, f: FrictionResult) -> int:
    """Write the result's ``/probe/friction`` trace; returns the count.

    Each sample's host stamp is its header stamp and MCAP publish time; the log time is the
    recorder's (:mod:`logs.writer`: never below the latest written), so the batch written after
    the drag keeps the file in log-time order."""
    s = friction_samples(f)
    cols = (s["stamp_ns"].tolist(), *(s[k].tolist() for k in _SAMPLE_FLOATS), s["phase"].tolist())
    for t, fn, ft, mu, v, ph in zip(*cols):
        log.write(FRICTION_TOPIC, FrictionSample(t, probe_id, fn, ft, mu, v, ph), t)
    return len(cols[0])


# ----------------------------------------------------------------------------- reading


def decoded(reader: Any, topic: str) -> Any:
    """The messages of ``topic`` that decoded (a message whose definition is missing or damaged comes
    back from the reader as raw bytes, with a problem recorded; it is left out here)."""
    if not reader.has_topic(topic):
        return
    for m in reader.messages(topic):
        if not isinstance(m.msg, (bytes, bytearray, memoryview)):
            yield m


def _json(d: Mapping[str, str], key: str, name: str) -> Any:
    try:
        return json.loads(d[key])
    except (json.JSONDecodeError, TypeError, RecursionError) as e:
        raise ValueError(f"{name}: metadata {key!r} is not valid JSON ({e})") from None


def _pair(v: Any, key: str, name: str) -> tuple[int, int]:
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in v)):
        raise ValueError(f"{name}: metadata {key!r} must be a list of two integers")
    return int(v[0]), int(v[1])


def logged_probe_ids(reader: Any) -> list[int]:
    """Probes with a complete record (windows logged) in this log, in id order."""
    out = []
    for name, d in reader.metadata().items():
        if name.startswith(METADATA_PREFIX) and "window_ns" in d and name[len(METADATA_PREFIX):].isdigit():
            out.append(int(name[len(METADATA_PREFIX):]))
    return sorted(out)


def read_probe_record(reader: Any, probe_id: int) -> ProbeRecord:
    """The parsed ``feelit.probe.<id>`` record of a log (ValueError, one line, if missing or malformed)."""
    name = f"{METADATA_PREFIX}{probe_id}"
    d = reader.metadata().get(name)
    if d is None:
        raise ValueError(f"probe {probe_id}: no probe record ({name} metadata) in this log")
    if "config_json" not in d:
        raise ValueError(f"{name}: no config_json")
    cj = _json(d, "config_json", name)
    if not isinstance(cj, dict):
        raise ValueError(f"{name}: config_json must be a JSON object of config sections, got {type(cj).__name__}")
    try:
        config = ProbeConfig.from_dict(cj)
    except (json.JSONDecodeError, TypeError, AttributeError, RecursionError) as e:
        raise ValueError(f"{name}: config_json is not a probe config ({type(e).__name__}: {e})") from None
    t = _json(d, "target_json", name) if "target_json" in d else None
    if not isinstance(t, dict) or "point_m" not in t:
        raise ValueError(f"{name}: target_json must be an object with point_m")
    try:
        target = Target(tuple(t["point_m"]), tuple(t.get("normal", (0.0, 0.0, 1.0))),  # type: ignore[arg-type]
                        region_id=str(t.get("region_id", "")), label=str(t.get("label", "")))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: target_json: {e}") from None
    window = tares = drag = wseq = aseq = None
    if "window_ns" in d:
        window = _pair(_json(d, "window_ns", name), "window_ns", name)
        tl = _json(d, "tare_windows_ns", name) if "tare_windows_ns" in d else None
        if not isinstance(tl, list) or not 1 <= len(tl) <= 2:
            raise ValueError(f"{name}: tare_windows_ns must be a list of one or two windows")
        tares = tuple(_pair(w, "tare_windows_ns", name) for w in tl)
        drag = _pair(_json(d, "drag_window_ns", name) if "drag_window_ns" in d else None, "drag_window_ns", name)
        if "wrench_seq" in d:
            wseq = _pair(_json(d, "wrench_seq", name), "wrench_seq", name)
        if "arm_seq" in d:
            aseq = _pair(_json(d, "arm_seq", name), "arm_seq", name)
    fmt_text = d.get("record_format", "1")
    return ProbeRecord(probe_id=int(probe_id), config=config, target=target, force=d.get("force") == "true",
                       aborted=d.get("aborted", ""), wrench_topic=d.get("wrench_topic", WRENCH_TOPIC),
                       arm_prefix=d.get("arm_prefix", ARM_PREFIX), window_ns=window, tare_windows_ns=tares,
                       drag_window_ns=drag, wrench_seq=wseq, arm_seq=aseq,
                       record_format=int(fmt_text) if fmt_text.isdigit() else 1)


def _in_seq_range(seq: np.ndarray, rng: tuple[int, int] | None) -> np.ndarray:
    """Mask of the logged (uint32) sequence numbers inside the record's range (wrap-around safe)."""
    if rng is None:
        return np.ones(len(seq), bool)
    first, last = rng[0] % _SEQ_MOD, rng[1] % _SEQ_MOD
    span = (last - first) % _SEQ_MOD
    return (np.asarray(seq, np.int64) - first) % _SEQ_MOD <= span


def probe_data_from_log(reader: Any, rec: ProbeRecord) -> ProbeData:
    """The probe's :class:`ProbeData`, read back from the log: exactly the samples the live
    extraction used (host ns = the MCAP publish time, which for logs written before the log-time
    convention of :mod:`logs.writer` is also their log time; float64 forces, the logged quaternions)."""
    if not rec.complete:
        raise ValueError(f"probe {rec.probe_id}: the probe did not finish its motion; nothing to recompute")
    assert rec.window_ns is not None and rec.tare_windows_ns is not None and rec.drag_window_ns is not None
    w0, w1 = rec.window_ns
    w = reader.wrench_arrays(rec.wrench_topic, w0, w1)
    a = reader.arm_states(rec.arm_prefix, w0, w1)
    mw = _in_seq_range(w["seq"], rec.wrench_seq)
    ma = _in_seq_range(a["seq"], rec.arm_seq) if len(a) else np.zeros(0, bool)
    if len(a):
        a = a[ma]
        pos = np.column_stack([a[k] for k in ("x", "y", "z")])
        quat = np.column_stack([a[k] for k in ("qx", "qy", "qz", "qw")])
        pose_ns = a["host_ns"]
    else:
        pos, quat, pose_ns = np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0, np.int64)
    return ProbeData(
        wrench_ns=np.ascontiguousarray(w["host_ns"][mw], dtype=np.int64),
        wrench=np.ascontiguousarray(w["wrench"][mw], dtype=np.float64),
        wrench_status=np.ascontiguousarray(w["status"][mw], dtype=np.uint32),
        pose_ns=np.ascontiguousarray(pose_ns, dtype=np.int64), position_m=np.ascontiguousarray(pos, np.float64),
        orientation_xyzw=np.ascontiguousarray(quat, np.float64), tare_windows_ns=rec.tare_windows_ns,
        drag_window_ns=rec.drag_window_ns, window_ns=rec.window_ns, wrench_seq=rec.wrench_seq, arm_seq=rec.arm_seq)


def _empty_samples() -> dict[str, np.ndarray]:
    out = {"log_time_ns": np.zeros(0, np.int64), "stamp_ns": np.zeros(0, np.int64),
           "probe_id": np.zeros(0, np.int64)}
    out.update({k: np.zeros(0, np.float64) for k in _SAMPLE_FLOATS})
    out["phase"] = np.zeros(0, "U1")
    return out


def friction_sample_arrays(reader: Any, topic: str = FRICTION_TOPIC) -> dict[str, np.ndarray]:
    """Every ``FrictionSample`` of ``topic`` as arrays, in log order: ``log_time_ns``, ``stamp_ns``,
    ``probe_id`` (int64), ``normal_force_n``, ``tangential_force_n`` [N], ``mu``, ``slip_speed_m_s``
    [m/s] (float64) and ``phase`` (str).

    Messages written with this project's definition are decoded from their CDR bytes in one
    vectorised pass (:func:`logs.fastcdr.decode_friction_samples`); a log with another
    definition of the type goes through the typed decoder.
    """
    if not reader.has_topic(topic):
        return _empty_samples()
    from logs import schema

    chans = [c for c in reader.channels.values() if c.topic == topic]
    chan = chans[0] if len(chans) == 1 else None
    sch = reader.schemas.get(chan.schema_id) if chan is not None else None
    fast = (sch is not None and chan is not None and chan.message_encoding == "cdr"
            and sch.name == FrictionSample.ROS_TYPE
            and sch.data.decode(errors="replace") == schema.full_definition(FrictionSample.ROS_TYPE))
    if fast:
        ms = list(reader.messages(topic, raw=True))
        if not ms:
            return _empty_samples()
        out = fastcdr.decode_friction_samples([m.msg for m in ms])
        if out is not None:
            out["log_time_ns"] = np.fromiter((m.log_time_ns for m in ms), np.int64, len(ms))
            return out
    ms = [m for m in reader.messages(topic) if isinstance(m.msg, FrictionSample)]
    if not ms:
        return _empty_samples()
    out = {"log_time_ns": np.array([m.log_time_ns for m in ms], np.int64),
           "stamp_ns": np.array([m.msg.stamp_ns for m in ms], np.int64),
           "probe_id": np.array([m.msg.probe_id for m in ms], np.int64)}
    out.update({k: np.array([getattr(m.msg, k) for m in ms], np.float64) for k in _SAMPLE_FLOATS})
    out["phase"] = np.array([m.msg.phase for m in ms])
    return out


@dataclass(frozen=True)
class LabelledMeasurement:
    """An accepted probe measurement of a surface whose class the operator named (``class`` in the
    targets file): one row for ``feelit table fit``."""

    label: str
    value: float
    sd: float
    kind: str  #: "static" or "kinetic"
    probe_id: int


def labelled_measurements(reader: Any) -> tuple[list[LabelledMeasurement], list[str]]:
    """The labelled, accepted measurements of a log, and one line per probe that is not one (why)."""
    results = {int(m.msg.probe_id): m.msg for m in decoded(reader, RESULT_TOPIC)}
    rows, skipped = [], []
    for name in sorted(reader.metadata()):
        if not name.startswith(METADATA_PREFIX) or not name[len(METADATA_PREFIX):].isdigit():
            continue
        pid = int(name[len(METADATA_PREFIX):])
        try:
            rec = read_probe_record(reader, pid)
        except ValueError as e:
            skipped.append(f"probe {pid}: {e}")
            continue
        res = results.get(pid)
        if not rec.target.label:
            skipped.append(f"probe {pid}: its target has no class")
        elif res is None or not res.accepted:
            skipped.append(f"probe {pid}: no accepted measurement ({rec.aborted or 'withheld by a quality flag'})")
        else:
            rows.append(LabelledMeasurement(rec.target.label, float(res.measurement_value),
                                            float(res.measurement_sd), str(res.measurement_kind), pid))
    return rows, skipped

"""Probe configuration: TOML -> frozen dataclasses, with sanity checks before anything moves.

Every value carries its unit in its name (``_mm``, ``_mm_s``, ``_n``, ``_s``,
``_hz``, ``_m``). Distances and speeds of the motion are in millimetres because
that is how an operator thinks about a probe; the routine converts to SI for
the :class:`~drivers.base.Arm` interface. Frames: the robot base frame.

The shipped defaults are in ``probe/data/probe_default.toml`` and equal the
dataclass defaults here (a test checks it). Load with :func:`load_config`
(file, then dotted ``section.key=value`` overrides); :meth:`ProbeConfig.validate`
refuses an insane config with a one-line :class:`ValueError` naming the reason.
"""
from __future__ import annotations

import dataclasses
import json
import math
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10 (Ubuntu 22.04, ROS 2 Humble): the same parser as a package
    import tomli as tomllib  # type: ignore[no-redef]
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from estimator import textio

__all__ = [
    "TargetConfig", "ApproachConfig", "TareConfig", "ContactConfig", "LoadConfig", "DragConfig",
    "RetractConfig", "FilterConfig", "ExtractionConfig", "ToolConfig", "SafetyConfig", "ProbeConfig",
    "Target", "load_config", "default_config_path", "DEFAULT_TOOL_ROTVEC_RAD", "BOUNDS", "WORKSPACE_LIMIT_M",
    "bounds_table",
]

#: tool z axis pointing down (-z of the base): rotation of pi about base x
DEFAULT_TOOL_ROTVEC_RAD = (math.pi, 0.0, 0.0)


def _t3(v: Sequence[float], name: str) -> tuple[float, float, float]:
    t = tuple(float(x) for x in v)
    if len(t) != 3 or not all(math.isfinite(x) for x in t):
        raise ValueError(f"{name} must be 3 finite numbers, got {list(v)!r}")
    return t  # type: ignore[return-value]


@dataclass(frozen=True)
class Target:
    """Where to probe: a point on the expected surface and its outward normal (base frame)."""

    point_m: tuple[float, float, float]
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    #: free-form region identifier the estimator uses (e.g. a map region id)
    region_id: str = ""
    #: the surface's class as the operator knows it (``class = "wood"`` in a targets file): a labelled
    #: measurement for ``feelit measurements`` -> ``feelit table fit``; "" = unknown (the usual case)
    label: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "point_m", _t3(self.point_m, "target point_m"))
        n = np.array(_t3(self.normal, "target normal"))
        norm = float(np.linalg.norm(n))
        if norm < 1e-9:
            raise ValueError("target normal must not be the zero vector")
        object.__setattr__(self, "normal", tuple(float(x) for x in n / norm))


@dataclass(frozen=True)
class TargetConfig:
    """The default target (the operator's session usually passes one per probe)."""

    point_m: tuple[float, float, float] = (0.4, 0.0, 0.0)
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    #: tool orientation during the probe (UR rotation vector, base frame)
    tool_rotvec_rad: tuple[float, float, float] = DEFAULT_TOOL_ROTVEC_RAD


@dataclass(frozen=True)
class ApproachConfig:
    standoff_mm: float = 30.0  #: approach pose: this far above the target along the normal
    speed_mm_s: float = 100.0
    accel_mm_s2: float = 500.0
    #: fast descent from the stand-off to this height above the expected surface, then search
    search_start_mm: float = 5.0
    #: travel between targets: rise this far above the higher of the start and the stand-off pose
    #: (base +z, capped 10 mm below the workspace box top), cross over, then descend onto the
    #: stand-off pose; 0 = one straight moveL.  Skipped when the stand-off is within 5 mm sideways.
    transit_lift_mm: float = 50.0


@dataclass(frozen=True)
class TareConfig:
    settle_s: float = 0.1  #: wait at rest before the tare window
    #: the tare window (mean of raw samples = bias); 1 s keeps the bias error of a 1.5 N-noise sensor
    #: at 1.5 N / sqrt(1000) = 0.05 N, i.e. 0.005 in mu at 10 N
    duration_s: float = 1.0
    #: tare again after the retract; extraction interpolates the bias between the two (drift)
    post_tare: bool = True


@dataclass(frozen=True)
class ContactConfig:
    search_speed_mm_s: float = 5.0
    threshold_n: float = 2.0  #: compensated normal force that means "contact"
    search_accel_mm_s2: float = 200.0


@dataclass(frozen=True)
class LoadConfig:
    target_force_n: float = 10.0
    #: force-mode speed limit along the normal
    max_speed_mm_s: float = 20.0
    #: the force must stay within this fraction of the target for settle_s before the drag
    settle_tolerance: float = 0.1
    settle_s: float = 0.2
    timeout_s: float = 3.0


@dataclass(frozen=True)
class DragConfig:
    #: drag direction in the surface plane (projected onto it and normalised)
    direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    length_mm: float = 30.0
    speed_mm_s: float = 10.0
    accel_mm_s2: float = 500.0
    #: force-mode deviation allowed on the tangential axes
    deviation_limit_mm: float = 5.0


@dataclass(frozen=True)
class RetractConfig:
    unload_s: float = 0.2  #: ramp the normal force down to unload_force_n over this time
    unload_force_n: float = 1.0
    speed_mm_s: float = 50.0
    accel_mm_s2: float = 500.0


@dataclass(frozen=True)
class FilterConfig:
    order: int = 4  #: Butterworth order (sosfiltfilt doubles the effective order)
    cutoff_hz: float = 10.0


@dataclass(frozen=True)
class ExtractionConfig:
    #: which coefficient becomes the estimator's measurement: "static" (as in the seed) or "kinetic"
    measurement: str = "static"
    #: kinetic = median over steady sliding after this much drag travel
    kinetic_start_mm: float = 5.0
    #: sliding must last at least this long for "slip detected"
    min_slide_mm: float = 3.0
    #: steady-sliding samples start this far past the slip onset (150 ms at 10 mm/s: the 10 Hz
    #: zero-phase filter has rung out after the force drop)
    onset_settle_mm: float = 1.5
    #: "normal force unstable" when the coefficient of variation of Fn exceeds this
    max_fn_cv: float = 0.2
    #: "direction inconsistent" when Ft deviates more than this from minus the drag direction
    direction_tolerance_deg: float = 30.0
    min_stick_samples: int = 20
    min_kinetic_samples: int = 100
    #: |F| at or above this counts as sensor saturation (besides the status bits)
    saturation_force_n: float = 190.0
    #: "contact lost": inside the drag window the filtered normal force stays below half of
    #: load.target_force_n (where mu is not computed either) for longer than this (10 ms = 0.1 mm
    #: at 10 mm/s; the 10 Hz filter smears a shorter dip)
    contact_loss_min_s: float = 0.010
    #: "tare inconsistent": the two tare windows' biases (tool gravity removed) differ by more than
    #: this (N, force norm): drift far beyond a sensor's, or a wrong tool mass or gravity sign when
    #: the tares are at different orientations
    max_tare_change_n: float = 1.0
    #: "direction inconsistent": the tool came back more than this along the drag direction
    reversal_mm: float = 1.0


@dataclass(frozen=True)
class ToolConfig:
    """Tool gravity compensation (only matters when the sensor rotates after the tare)."""

    mass_kg: float = 0.0
    #: centre of mass in the sensor frame
    cog_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: "tool": the sensor frame turns with the tool (flange sensor); "base": the sensor reports
    #: in the base frame (the UR's built-in TCP sensor)
    sensor_frame: str = "tool"
    #: orientation of the sensor axes in the TCP frame (rotation vector)
    sensor_rotvec_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SafetyConfig:
    max_normal_force_n: float = 40.0
    max_tangential_force_n: float = 30.0
    #: contact search gives up this far beyond the expected surface
    max_travel_mm: float = 10.0
    workspace_min_m: tuple[float, float, float] = (-0.9, -0.9, -0.1)
    workspace_max_m: tuple[float, float, float] = (0.9, 0.9, 0.9)
    ft_stale_s: float = 0.020
    max_duration_s: float = 60.0
    #: the routine reads the streams, checks every limit and updates commands this often
    control_period_s: float = 0.002
    #: deceleration of the emergency stop
    stop_decel_mm_s2: float = 3000.0
    #: retract after an abort only this far along the normal
    abort_retract_mm: float = 20.0
    #: no arm state for this long aborts (stale_arm); the UR streams at 500 Hz (CB3: 125 Hz)
    arm_stale_s: float = 0.1
    #: the monitor loop not running for this long aborts (overrun): every limit went unchecked
    overrun_s: float = 0.1
    #: the arm's own TCP force (actual_TCP_force) may exceed the sensor's by this much before the
    #: probe aborts sensor_mismatch (the arm's estimate is good to roughly +-10 N on CB3, less on e-Series)
    max_force_mismatch_n: float = 25.0
    #: run a force ceiling on the UR controller itself (drivers.ur_guard): the control script halts
    #: when the magnitude of the arm's TCP force exceeds controller_force_ceiling_n, even when this
    #: client is frozen or dead. Off only for controllers whose script cannot take it
    controller_guard: bool = True
    #: the controller-side ceiling (N, the arm's own TCP force). At least max_normal_force_n +
    #: max_force_mismatch_n (it must not stop what the client allows), below the 150 N protective stop
    controller_force_ceiling_n: float = 70.0
    #: pause Python's garbage collector during a probe (probe.realtime.quiet_gc)
    pause_gc: bool = True
    #: SCHED_FIFO priority of the monitor thread, the F/T reader and the arm state poller during a
    #: session (probe.realtime.rt_thread); 0 = normal scheduling (the default). Where the OS refuses
    #: it, one warning and normal priority. Off by default: on the mock cell, whose controller and
    #: sensor share the host, a real-time client starved them (1 demo of 5 aborted stale_ft with 50,
    #: 0 of 3 with 0); on a real arm's PC (controller elsewhere) set it, e.g. 50, with an rtprio limit
    rt_priority: int = 0
    #: the arm is the mock cell on this host (its controller shares the host, and it may run faster
    #: than real time): the staleness limits may then be relaxed up to MOCK_CELL_STALE_MAX_S.
    #: `feelit probe` refuses it on a real arm
    mock_cell: bool = False


#: Allowed range of every safety-relevant value: (low, high, why). Refused outside it before
#: anything moves (``ProbeConfig.validate``); docs/probe.md's bounds table is made from this.
BOUNDS: dict[str, tuple[float, float, str]] = {
    "safety.max_normal_force_n": (1.0, 150.0, "150 N is the UR's default protective-stop force limit; the "
                                              "monitor must trip before the controller does"),
    "safety.max_tangential_force_n": (1.0, 150.0, "as the normal force ceiling"),
    "load.target_force_n": (0.5, 60.0, "a probe tip, not a press; also at most safety.max_normal_force_n"),
    "safety.stop_decel_mm_s2": (500.0, 20000.0, "below 500 mm/s^2 a 100 mm/s motion coasts 10 mm after a stop; "
                                                "20 m/s^2 is far beyond what a stop of a loaded tool needs"),
    "safety.ft_stale_s": (0.002, 0.1, "a 1 kHz sensor is late after a few ms; 100 ms is the RTDE watchdog "
                                      "period: a longer blind time means nobody is watching"),
    "safety.arm_stale_s": (0.008, 0.2, "one CB3 state period (125 Hz) to twice the RTDE watchdog period"),
    "safety.overrun_s": (0.01, 0.2, "as arm_stale_s: a loop that stalls longer is not monitoring"),
    "safety.control_period_s": (0.001, 0.01, "at least the 500 Hz arm stream's rate; at most half of "
                                             "ft_stale_s (also checked)"),
    "safety.max_travel_mm": (0.5, 30.0, "how far past the expected surface a search or force mode may go"),
    "safety.max_duration_s": (1.0, 600.0, "a probe takes seconds; ten minutes is a hung probe"),
    "safety.abort_retract_mm": (1.0, 100.0, "a short back-off along the normal, not a transit move"),
    "safety.controller_force_ceiling_n": (10.0, 150.0, "a backstop above the client's limits (also checked: at "
                                                       "least max_normal_force_n + max_force_mismatch_n), below "
                                                       "the UR's 150 N default protective-stop limit"),
    "safety.rt_priority": (0, 90, "SCHED_FIFO priority (0 = normal scheduling); above 90 competes with the "
                                  "kernel's own real-time threads"),
    "safety.max_force_mismatch_n": (5.0, 100.0, "the arm's force estimate is good to about 10 N (CB3), "
                                                "less on e-Series; 100 N would hide a blind sensor"),
    "approach.speed_mm_s": (1.0, 250.0, "250 mm/s: the usual reduced-mode tool speed for collaborative work"),
    "approach.accel_mm_s2": (10.0, 2000.0, "2 m/s^2 is brisk for a tool near a surface"),
    "retract.speed_mm_s": (1.0, 250.0, "as approach.speed_mm_s"),
    "retract.accel_mm_s2": (10.0, 2000.0, "as approach.accel_mm_s2"),
    "contact.search_speed_mm_s": (0.5, 20.0, "contact is seen within one staleness window: at 20 mm/s and 20 ms "
                                             "the tool overshoots 0.4 mm before the stop"),
    "contact.search_accel_mm_s2": (10.0, 2000.0, "as approach.accel_mm_s2"),
    "contact.threshold_n": (0.2, 20.0, "above the sensor noise, below the target force (also checked)"),
    "load.max_speed_mm_s": (0.01, 50.0, "force mode's speed limit along the normal (slow is safe)"),
    "drag.speed_mm_s": (0.5, 50.0, "at 1 kHz, 50 mm/s leaves 20 samples per mm of drag"),
    "drag.accel_mm_s2": (10.0, 2000.0, "as approach.accel_mm_s2"),
    "drag.length_mm": (3.0, 500.0, "at least the minimum sliding length; 500 mm is a long drag"),
    "drag.deviation_limit_mm": (0.5, 20.0, "force mode's allowed deviation on the tangential axes"),
    "approach.standoff_mm": (2.0, 200.0, "the approach pose above the target"),
    "approach.transit_lift_mm": (0.0, 300.0, "the lift between targets"),
    "filter.cutoff_hz": (0.5, 200.0, "the drag's force content is below a few Hz; 200 Hz is a 1 kHz sensor's"),
    "tool.mass_kg": (0.0, 20.0, "a UR's payload is at most 20 kg (UR20)"),
}
#: the limits the mock cell (``safety.mock_cell``) may relax, and how far (s)
MOCK_CELL_RELAXABLE = frozenset({"safety.ft_stale_s", "safety.arm_stale_s", "safety.overrun_s"})
MOCK_CELL_STALE_MAX_S = 1.0
#: each workspace coordinate (m) within this of the base: beyond every UR's reach (UR30: 1.3 m)
WORKSPACE_LIMIT_M = 2.0


_SECTIONS: dict[str, type] = {
    "target": TargetConfig, "approach": ApproachConfig, "tare": TareConfig, "contact": ContactConfig,
    "load": LoadConfig, "drag": DragConfig, "retract": RetractConfig, "filter": FilterConfig,
    "extraction": ExtractionConfig, "tool": ToolConfig, "safety": SafetyConfig,
}


@dataclass(frozen=True)
class ProbeConfig:
    target: TargetConfig = field(default_factory=TargetConfig)
    approach: ApproachConfig = field(default_factory=ApproachConfig)
    tare: TareConfig = field(default_factory=TareConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    load: LoadConfig = field(default_factory=LoadConfig)
    drag: DragConfig = field(default_factory=DragConfig)
    retract: RetractConfig = field(default_factory=RetractConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    extraction: ExtractionConfig = field(default_factory=ExtractionConfig)
    tool: ToolConfig = field(default_factory=ToolConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    # ------------------------------------------------------------------ (de)serialisation
    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ProbeConfig":
        """Build from nested sections (as TOML gives); unknown sections or keys are refused."""
        kwargs: dict[str, Any] = {}
        for sec, val in d.items():
            if sec not in _SECTIONS:
                raise ValueError(f"probe config: unknown section [{sec}] (known: {', '.join(_SECTIONS)})")
            if not isinstance(val, Mapping):
                raise ValueError(f"probe config: [{sec}] must be a table")
            kwargs[sec] = _build(_SECTIONS[sec], val, sec)
        return cls(**kwargs)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for f in dataclasses.fields(self):
            sec = getattr(self, f.name)
            out[f.name] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(sec).items()}
        return out

    def to_json(self) -> str:
        """Exact, round-trippable text (floats as repr) for the session log."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "ProbeConfig":
        return cls.from_dict(json.loads(text))

    def with_overrides(self, overrides: Mapping[str, Any]) -> "ProbeConfig":
        """Apply dotted overrides ``{"filter.cutoff_hz": 5}``; string values are parsed as TOML values."""
        d = self.to_dict()
        for key, value in overrides.items():
            sec, _, name = key.partition(".")
            if sec not in d or not name:
                raise ValueError(f"probe config: override {key!r} must be section.key with a known section")
            if name not in d[sec]:
                raise ValueError(f"probe config: unknown key {name!r} in [{sec}]")
            d[sec][name] = _parse_value(value) if isinstance(value, str) else value
        return ProbeConfig.from_dict(d)

    def target_default(self) -> Target:
        return Target(self.target.point_m, self.target.normal)

    # ------------------------------------------------------------------ derived geometry
    def frame(self, target: Target) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit normal ``n``, drag direction ``t1`` (in the plane) and ``t2 = n x t1``."""
        n = np.array(target.normal, dtype=float)
        d = np.array(self.drag.direction, dtype=float)
        t1 = d - (d @ n) * n
        norm = float(np.linalg.norm(t1))
        if norm < 1e-6:
            raise ValueError("drag direction is parallel to the surface normal: no direction in the surface plane")
        t1 = t1 / norm
        return n, t1, np.cross(n, t1)

    def nominal_duration_s(self) -> float:
        """A rough duration of a probe without faults (for the max-duration check)."""
        a, c, dr, r, ld, tr = self.approach, self.contact, self.drag, self.retract, self.load, self.tare
        t = (tr.settle_s + tr.duration_s) * (2 if tr.post_tare else 1)
        t += (a.standoff_mm - a.search_start_mm) / a.speed_mm_s + a.speed_mm_s / a.accel_mm_s2
        t += (a.search_start_mm + 1.0) / c.search_speed_mm_s
        t += ld.settle_s + dr.length_mm / dr.speed_mm_s + r.unload_s
        t += (a.standoff_mm + dr.length_mm) / r.speed_mm_s + 2 * r.speed_mm_s / r.accel_mm_s2
        return t

    # ------------------------------------------------------------------ validation
    def _check_finite(self) -> None:
        """Every number of every section is finite and of its field's type (no booleans for numbers)."""
        for sec_f in dataclasses.fields(self):
            sec = getattr(self, sec_f.name)
            for f in dataclasses.fields(sec):
                v = getattr(sec, f.name)
                vals = v if isinstance(v, tuple) else (v,)
                for x in vals:
                    if isinstance(f.default, bool):
                        continue
                    if isinstance(x, bool) or (isinstance(x, (int, float)) and not math.isfinite(x)):
                        raise ValueError(f"probe config: {sec_f.name}.{f.name} must be finite numbers, got {v!r}")

    def validate(self, target: Target | None = None) -> Target:
        """Refuse an insane config (and target) before anything moves; return the target used."""
        tgt = target if target is not None else self.target_default()
        positive = [
            ("approach.standoff_mm", self.approach.standoff_mm), ("approach.speed_mm_s", self.approach.speed_mm_s),
            ("approach.accel_mm_s2", self.approach.accel_mm_s2),
            ("approach.search_start_mm", self.approach.search_start_mm),
            ("tare.duration_s", self.tare.duration_s),
            ("contact.search_speed_mm_s", self.contact.search_speed_mm_s),
            ("contact.threshold_n", self.contact.threshold_n),
            ("contact.search_accel_mm_s2", self.contact.search_accel_mm_s2),
            ("load.target_force_n", self.load.target_force_n), ("load.max_speed_mm_s", self.load.max_speed_mm_s),
            ("load.settle_tolerance", self.load.settle_tolerance), ("load.timeout_s", self.load.timeout_s),
            ("drag.length_mm", self.drag.length_mm), ("drag.speed_mm_s", self.drag.speed_mm_s),
            ("drag.accel_mm_s2", self.drag.accel_mm_s2), ("drag.deviation_limit_mm", self.drag.deviation_limit_mm),
            ("retract.unload_s", self.retract.unload_s), ("retract.speed_mm_s", self.retract.speed_mm_s),
            ("retract.accel_mm_s2", self.retract.accel_mm_s2),
            ("filter.cutoff_hz", self.filter.cutoff_hz),
            ("extraction.min_slide_mm", self.extraction.min_slide_mm),
            ("extraction.max_fn_cv", self.extraction.max_fn_cv),
            ("extraction.saturation_force_n", self.extraction.saturation_force_n),
            ("extraction.contact_loss_min_s", self.extraction.contact_loss_min_s),
            ("extraction.max_tare_change_n", self.extraction.max_tare_change_n),
            ("extraction.reversal_mm", self.extraction.reversal_mm),
            ("safety.max_normal_force_n", self.safety.max_normal_force_n),
            ("safety.max_tangential_force_n", self.safety.max_tangential_force_n),
            ("safety.max_travel_mm", self.safety.max_travel_mm), ("safety.ft_stale_s", self.safety.ft_stale_s),
            ("safety.max_duration_s", self.safety.max_duration_s),
            ("safety.control_period_s", self.safety.control_period_s),
            ("safety.stop_decel_mm_s2", self.safety.stop_decel_mm_s2),
            ("safety.abort_retract_mm", self.safety.abort_retract_mm),
        ]
        self._check_finite()
        for name, v in positive:
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"probe config: {name} must be a positive number, got {v!r}")
        for name, (lo, hi, why) in BOUNDS.items():
            sec, key = name.split(".")
            v = getattr(getattr(self, sec), key)
            if self.safety.mock_cell and name in MOCK_CELL_RELAXABLE:
                hi, why = MOCK_CELL_STALE_MAX_S, why + "; up to 1 s on the mock cell"
            if not lo <= v <= hi:
                raise ValueError(f"probe config: {name} = {v:g} is outside [{lo:g}, {hi:g}] ({why})")
        for name in ("safety.workspace_min_m", "safety.workspace_max_m"):
            v = getattr(self.safety, name.split(".")[1])
            if max(abs(x) for x in v) > WORKSPACE_LIMIT_M:
                raise ValueError(f"probe config: {name} {list(v)} is beyond {WORKSPACE_LIMIT_M:g} m of the base "
                                 f"(no UR reaches that far)")
        nonneg = [("tare.settle_s", self.tare.settle_s), ("load.settle_s", self.load.settle_s),
                  ("retract.unload_force_n", self.retract.unload_force_n),
                  ("extraction.kinetic_start_mm", self.extraction.kinetic_start_mm),
                  ("extraction.onset_settle_mm", self.extraction.onset_settle_mm),
                  ("tool.mass_kg", self.tool.mass_kg), ("approach.transit_lift_mm", self.approach.transit_lift_mm)]
        for name, v in nonneg:
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"probe config: {name} must be >= 0, got {v!r}")
        s, ld, c = self.safety, self.load, self.contact
        if ld.target_force_n > s.max_normal_force_n:
            raise ValueError(f"probe config: load.target_force_n {ld.target_force_n} N is above "
                             f"safety.max_normal_force_n {s.max_normal_force_n} N")
        if s.controller_force_ceiling_n < s.max_normal_force_n + s.max_force_mismatch_n:
            raise ValueError(f"probe config: safety.controller_force_ceiling_n {s.controller_force_ceiling_n:g} N is "
                             f"below safety.max_normal_force_n + safety.max_force_mismatch_n "
                             f"({s.max_normal_force_n:g} + {s.max_force_mismatch_n:g} N): the controller would halt "
                             f"forces the client allows; raise it explicitly (it is never raised for you)")
        if c.threshold_n >= ld.target_force_n:
            raise ValueError(f"probe config: contact.threshold_n {c.threshold_n} N must be below "
                             f"load.target_force_n {ld.target_force_n} N")
        if self.retract.unload_force_n >= ld.target_force_n:
            raise ValueError("probe config: retract.unload_force_n must be below load.target_force_n")
        if ld.settle_tolerance >= 1:
            raise ValueError("probe config: load.settle_tolerance is a fraction of the target force, must be < 1")
        if self.approach.search_start_mm >= self.approach.standoff_mm:
            raise ValueError("probe config: approach.search_start_mm must be below approach.standoff_mm")
        if s.control_period_s > s.ft_stale_s / 2:
            raise ValueError(f"probe config: safety.control_period_s {s.control_period_s} s must be at most half "
                             f"of safety.ft_stale_s {s.ft_stale_s} s")
        if not (isinstance(self.filter.order, int) and 1 <= self.filter.order <= 8):
            raise ValueError(f"probe config: filter.order must be an integer 1..8, got {self.filter.order!r}")
        if self.filter.cutoff_hz > 200:
            raise ValueError(f"probe config: filter.cutoff_hz {self.filter.cutoff_hz} Hz is above 200 Hz")
        ex = self.extraction
        if ex.measurement not in ("static", "kinetic"):
            raise ValueError(f"probe config: extraction.measurement must be 'static' or 'kinetic', got {ex.measurement!r}")
        if ex.kinetic_start_mm >= self.drag.length_mm:
            raise ValueError("probe config: extraction.kinetic_start_mm must be below drag.length_mm")
        if not 0 < ex.direction_tolerance_deg < 90:
            raise ValueError("probe config: extraction.direction_tolerance_deg must be in (0, 90)")
        if ex.min_stick_samples < 3 or ex.min_kinetic_samples < 3:
            raise ValueError("probe config: extraction.min_*_samples must be at least 3")
        if self.tool.sensor_frame not in ("tool", "base"):
            raise ValueError(f"probe config: tool.sensor_frame must be 'tool' or 'base', got {self.tool.sensor_frame!r}")
        lo, hi = np.array(s.workspace_min_m), np.array(s.workspace_max_m)
        if not np.all(lo < hi):
            raise ValueError("probe config: safety.workspace_min_m must be below workspace_max_m on every axis")
        nominal = self.nominal_duration_s()
        if s.max_duration_s < nominal:
            raise ValueError(f"probe config: safety.max_duration_s {s.max_duration_s} s is shorter than a nominal "
                             f"probe ({nominal:.1f} s)")
        # geometry: the tool must point into the surface (its z axis along -normal)
        n, t1, _ = self.frame(tgt)
        tool_z = Rotation.from_rotvec(self.target.tool_rotvec_rad).as_matrix()[:, 2]
        tilt_deg = math.degrees(math.acos(max(-1.0, min(1.0, float(-tool_z @ n)))))
        if tilt_deg > 5.0:
            raise ValueError(f"probe config: the tool's z axis is {tilt_deg:.1f} deg away from the target's inward "
                             f"normal (max 5 deg): set target.tool_rotvec_rad to face the surface")
        # every point the probe will visit must be inside the workspace box
        p = np.array(tgt.point_m)
        mm = 1e-3
        points = {
            "target": p,
            "approach pose": p + n * self.approach.standoff_mm * mm,
            "deepest contact search point": p - n * s.max_travel_mm * mm,
            "end of the drag": p + t1 * self.drag.length_mm * mm,
            "retract pose after the drag": p + t1 * self.drag.length_mm * mm + n * self.approach.standoff_mm * mm,
            "highest abort retract": p + t1 * self.drag.length_mm * mm + n * s.abort_retract_mm * mm,
        }
        for what, q in points.items():
            if np.any(q < lo) or np.any(q > hi):
                raise ValueError(f"probe config: the {what} {np.round(q, 4).tolist()} m is outside the workspace "
                                 f"box {list(s.workspace_min_m)}..{list(s.workspace_max_m)} m")
        return tgt


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):
        return text


def _build(cls: type, d: Mapping[str, Any], sec: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kw: dict[str, Any] = {}
    for k, v in d.items():
        if k not in fields:
            raise ValueError(f"probe config: unknown key {k!r} in [{sec}] (known: {', '.join(fields)})")
        default = fields[k].default
        if isinstance(default, tuple):
            if not isinstance(v, (list, tuple)) or len(v) != len(default):
                raise ValueError(f"probe config: {sec}.{k} must be a list of {len(default)} numbers, got {v!r}")
            try:
                v = tuple(float(x) for x in v)
            except (TypeError, ValueError):
                raise ValueError(f"probe config: {sec}.{k} must be numbers, got {v!r}") from None
        elif isinstance(default, bool):
            if not isinstance(v, bool):
                raise ValueError(f"probe config: {sec}.{k} must be true or false, got {v!r}")
        elif isinstance(default, int):
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"probe config: {sec}.{k} must be an integer, got {v!r}")
        elif isinstance(default, float):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"probe config: {sec}.{k} must be a number, got {v!r}")
            v = float(v)
        elif isinstance(default, str):
            if not isinstance(v, str):
                raise ValueError(f"probe config: {sec}.{k} must be a string, got {v!r}")
        kw[k] = v
    return cls(**kw)


def default_config_path() -> Path:
    return Path(str(resources.files("probe") / "data" / "probe_default.toml"))


def load_config(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None,
                *, validate: bool = True) -> ProbeConfig:
    """Load a probe config TOML (``None``: the shipped defaults), apply dotted overrides, validate."""
    p = Path(path) if path is not None else default_config_path()
    data = textio.load_toml(p, "probe config")
    try:
        cfg = ProbeConfig.from_dict(data)
    except ValueError as e:  # name the file: "probe config FILE: [drag] ..."
        raise ValueError(f"probe config {p}: {str(e).removeprefix('probe config: ')}") from None
    if overrides:
        cfg = cfg.with_overrides(overrides)
    if validate:
        cfg.validate()
    return cfg


def bounds_table() -> str:
    """The bounds of :data:`BOUNDS` as a Markdown table (docs/probe.md holds this text; a test checks)."""
    rows = ["| value | default | allowed | why |", "|---|---|---|---|"]
    d = ProbeConfig()
    for name, (lo, hi, why) in BOUNDS.items():
        sec, key = name.split(".")
        rows.append(f"| `{name}` | {getattr(getattr(d, sec), key):g} | {lo:g} to {hi:g} | {why} |")
    rows.append(f"| `safety.workspace_min_m`, `_max_m` | see below | within {WORKSPACE_LIMIT_M:g} m of the base "
                f"on each axis | beyond every UR's reach |")
    return "\n".join(rows) + "\n"

"""``feelit ft SPEC`` and ``feelit arm IP``: check a sensor or an arm alone, before anything moves.

``feelit ft SPEC [--seconds N] [--tare]`` opens any force-torque sensor (no robot), streams for N
seconds and prints its identity, the measured rate, drops, the noise (sd per axis over the window)
and the live values (compensated after ``--tare``): the first thing to run after wiring a sensor.
Then what that noise means for a probe (:mod:`probe.precision`): the worst-case friction errors
at the probe settings (``--config``, ``--set``; the shipped defaults otherwise), and the drag
speed and tare length that reach ``--goal-static`` / ``--goal-kinetic`` (for a tip up to
``--tip-stiffness``). Keep the sensor still and
out of contact while it measures: motion counts as noise.

``feelit arm IP`` reads the arm's identity, modes, remote-control setting and TCP pose through
the dashboard server and the RTDE receive interface only: no control script is uploaded, so a
pendant program keeps running and nothing moves.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any

__all__ = ["register", "precision_report", "sensor_precision"]


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not 0.2 <= v <= 3600:
        raise argparse.ArgumentTypeError(f"expected 0.2 to 3600 seconds, got {text!r}")
    return v


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("ft", help="check a force-torque sensor alone: identity, rate, drops, noise, values",
                              description="Open a force-torque sensor (no robot), stream for a while and report.")
    p.add_argument("spec", help="can:<interface>:<channel>[@bitrate], serial:<port>[@baud] or ur:<host>")
    p.add_argument("--seconds", type=_positive, default=3.0, help="how long to stream [3]")
    p.add_argument("--tare", action="store_true", help="tare first (at rest, out of contact); show compensated values")
    p.add_argument("--config", metavar="FILE", help="probe config TOML for the precision estimate [the shipped defaults]")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a probe config value (repeatable)")
    from probe.precision import Goals

    p.add_argument("--goal-static", type=float, default=Goals().static, metavar="ERR",
                   help=f"worst static-coefficient error (of 20 probes) to reach [{Goals().static:g}]")
    p.add_argument("--goal-kinetic", type=float, default=Goals().kinetic, metavar="ERR",
                   help=f"worst kinetic-coefficient error (of 20 probes) to reach [{Goals().kinetic:g}]")
    p.add_argument("--tip-stiffness", type=float, default=3000.0, metavar="N_PER_M",
                   help="the probe tip's tangential stiffness, at most (a stiffer tip has a shorter stick ramp) [3000]")
    p.set_defaults(func=_ft_cmd)
    a = subparsers.add_parser("arm", help="check a UR arm without moving it: identity, modes, remote control, pose",
                              description="Read a UR arm's identity, modes and TCP pose (dashboard + RTDE receive; "
                                          "no control script is uploaded, nothing moves).")
    a.add_argument("host", metavar="IP", help="the UR controller's address")
    a.set_defaults(func=_arm_cmd)


def _fmt6(v: Any) -> str:
    return "  ".join(f"{x:+8.3f}" for x in v)


def _ft_cmd(args: argparse.Namespace) -> int:
    import numpy as np

    from drivers import open_ft
    from probe.config import load_config
    from probe.precision import Envelope, Goals

    from .cell import parse_overrides

    # bad input is exit 2, before the sensor is opened
    for flag, v in (("--goal-static", args.goal_static), ("--goal-kinetic", args.goal_kinetic)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{flag} must be a positive coefficient error, got {v!r}")
    goals = Goals(args.goal_static, args.goal_kinetic)
    if not (math.isfinite(args.tip_stiffness) and args.tip_stiffness > 0):
        raise ValueError(f"--tip-stiffness must be a positive stiffness (N/m), got {args.tip_stiffness!r}")
    envelope = Envelope(tip_stiffness_max_n_m=args.tip_stiffness)
    cfg = load_config(args.config, parse_overrides(args.overrides))

    kw: dict[str, Any] = {}
    if args.spec.startswith("can:slcan:"):
        kw["sleep_after_open"] = 0.5
    with open_ft(args.spec, **kw) as ft:
        info = ft.info
        print(f"sensor: {info.kind} {info.model} serial {info.serial or '?'} firmware {info.firmware or '?'} "
              f"at {info.address}")
        ft.wait_for_sample(timeout_s=2.0)
        if args.tare:
            bias = ft.tare()
            print(f"tared: bias fx fy fz (N) tx ty tz (Nm) {_fmt6(bias)}")
        h0 = ft.health()
        with ft.subscribe(maxsize=1_000_000) as sub:
            t0 = time.monotonic()
            next_print = t0
            while time.monotonic() - t0 < args.seconds:
                time.sleep(0.05)
                if time.monotonic() >= next_print:
                    s = ft.latest_compensated() if args.tare else ft.latest()
                    if s is not None:
                        print(f"  {'compensated' if args.tare else 'raw':<11} {_fmt6(s.wrench())}")
                    next_print += 0.5
                if ft.error is not None:
                    break
            samples = sub.drain()
            elapsed = time.monotonic() - t0
        h1 = ft.health()
        if ft.error is not None:
            print(f"sensor error: {ft.error}", file=sys.stderr)
            return 3
    n = len(samples)
    w = np.array([s.wrench() for s in samples]) if n else np.zeros((0, 6))
    rate = n / elapsed if elapsed > 0 else math.nan
    print(f"rate: {rate:.1f} samples/s over {elapsed:.1f} s (nominal {ft.nominal_rate_hz:g} Hz); drops "
          f"{h1.drops - h0.drops}, CRC errors {h1.crc_errors - h0.crc_errors}, framing errors "
          f"{h1.framing_errors - h0.framing_errors}")
    if n >= 2:
        sd = w.std(axis=0, ddof=1)
        print(f"noise (sd over the window): fx fy fz {sd[0]:.3f} {sd[1]:.3f} {sd[2]:.3f} N, "
              f"tx ty tz {sd[3]:.4f} {sd[4]:.4f} {sd[5]:.4f} Nm")
        print(f"mean (raw): {_fmt6(w.mean(axis=0))}")
        print(precision_report(force_noise_n(w), rate, cfg, goals, envelope))
    else:
        print("no samples in the window: is the sensor streaming?", file=sys.stderr)
        return 3
    return 0


def force_noise_n(wrenches: Any) -> float:
    """The noise a probe sees from (N, 6) wrench samples at rest: the sd of the noisiest force axis (N)."""
    import numpy as np

    return float(np.max(np.asarray(wrenches, dtype=np.float64)[:, :3].std(axis=0, ddof=1)))


def precision_report(noise_n: float, rate_hz: float, cfg: Any, goals: Any, env: Any = None) -> str:
    """Two lines: the worst-case errors a probe with ``cfg`` gets from this noise (N, per force
    axis) and rate, and the settings that reach ``goals`` (:func:`probe.precision.recommend`), for
    the surfaces and tips of ``env`` (default :class:`~probe.precision.Envelope`)."""
    from probe.precision import Envelope, predict, recommend

    if not noise_n > 0 or not rate_hz > 0:
        return "precision: no noise measured (a constant signal): nothing to estimate"
    env = env or Envelope()
    p = predict(noise_n, rate_hz, cfg, env)
    lines = [f"precision of a probe at {cfg.load.target_force_n:g} N, {cfg.drag.speed_mm_s:g} mm/s, "
             f"{cfg.tare.duration_s:g} s tares with this noise ({noise_n:.3f} N at {rate_hz:.0f} Hz), worst of "
             f"20 probes for mu_s {env.mu_static_min:g}-{env.mu_static_max:g} and a tip up to "
             f"{env.tip_stiffness_max_n_m:g} N/m: static +-{p.static_worst:.4f}, kinetic +-{p.kinetic_worst:.4f}"]
    if p.meets(goals):
        lines.append(f"goals (static {goals.static:g}, kinetic {goals.kinetic:g}) met at these settings")
        return "\n".join(lines)
    r = recommend(noise_n, rate_hz, cfg, goals, env)
    q = r.prediction
    what = "reach" if r.met else "come closest to"
    lines.append(f"settings that {what} the goals (static {goals.static:g}, kinetic {goals.kinetic:g}): "
                 f"{r.set_flags()} (static +-{q.static_worst:.4f}, kinetic +-{q.kinetic_worst:.4f}; tares and drag "
                 f"{q.seconds:.0f} s a probe instead of {p.seconds:.0f} s)"
                 + ("" if r.met else "; a higher load.target_force_n helps both, if the surface allows it"))
    return "\n".join(lines)


#: how long the sensor is read at rest before the plan is confirmed, for its noise (s)
PRECISION_WINDOW_S = 0.5


def sensor_precision(ft: Any, cfg: Any, window_s: float = PRECISION_WINDOW_S) -> str:
    """The sensor's noise over ``window_s`` at rest (the noisiest force axis), and what it means for
    these probe settings (:func:`feelit.check_cmd.precision_report`: the worst-case errors, and the
    settings that reach the default goals when these do not). Nothing moves."""
    import numpy as np

    from probe.precision import Goals

    with ft.subscribe(maxsize=100_000) as sub:
        t0 = time.monotonic()
        time.sleep(window_s)
        samples = sub.drain()
        elapsed = time.monotonic() - t0
    if len(samples) < 10:
        return f"sensor noise: only {len(samples)} samples in {window_s:g} s at rest: no precision estimate"
    return precision_report(force_noise_n(np.array([s.wrench() for s in samples])), len(samples) / elapsed, cfg,
                            Goals())


def _arm_cmd(args: argparse.Namespace) -> int:
    from drivers.ur import inspect_arm

    r = inspect_arm(args.host)
    remote = {True: "on", False: "OFF (switch the pendant to Remote)", None: "n/a (PolyScope < 5.6)"}[r.remote_control]
    print(f"arm:     {r.model} serial {r.serial or '?'} software {r.software} at ur:{r.host}")
    print(f"modes:   robot {r.robot_mode.name}, safety {r.safety_mode.name}, program {r.program_state}, "
          f"remote control {remote}")
    p = r.tcp_pose
    print(f"TCP:     x {p[0]:+.4f} y {p[1]:+.4f} z {p[2]:+.4f} m, rotation vector {p[3]:+.4f} {p[4]:+.4f} "
          f"{p[5]:+.4f} rad (base frame)")
    print(f"RTDE:    {r.rtde_rate_hz:g} Hz state stream; nothing was uploaded or moved")
    ready = r.robot_mode.name == "RUNNING" and r.safety_mode.name == "NORMAL" and r.remote_control is not False
    if not ready:
        print("not ready for feelit probe: needs robot mode RUNNING (brakes released), safety NORMAL and remote "
              "control on", file=sys.stderr)
        return 3
    return 0

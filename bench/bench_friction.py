"""Friction-extraction benchmark on independently generated traces (not the simulated cell).

    PYTHONPATH=. .venv/bin/python bench/bench_friction.py [--seeds 20] [--adv-seeds 10] [--quick]

The traces come from ``tests/probe/frictiongen.py`` (its own contact physics: tip spring with
Coulomb breakaway and ringing, stick-slip ripple, force-controlled Fn fluctuating 1..5 % at 1..10 Hz,
tip stiffness 300..3000 N/m, bias +-4 N with drift, tool gravity with a wobbling, rotated and tilted
sensor, 10 degree slopes on every other seed, host-stamp jitter; the UR built-in sensor: base frame,
500 Hz, 1.5 N). Per row (coefficient pair x sensor/noise, ``--seeds`` probes): worst and rms error of
the static and kinetic coefficients, the coverage of the +-1 sd and +-2 sd intervals (static:
``mu_static_sd``; kinetic: ``mu_kinetic_se``, its standard error, which is ``measurement_sd`` for a
kinetic measurement), the median reported sd (the row's noise floor: the worst of 20 Gaussian
errors is typically 2.2-2.5 sd), and how many probes raised a flag. Then the adversarial cases and whether
each got its expected flag.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "probe"))

from frictiongen import Case, adversarial_cases, generate, sweep_cases  # noqa: E402
from probe.friction import QualityFlag, extract_friction  # noqa: E402


def _stats(err: np.ndarray, sd: np.ndarray) -> tuple[float, float, float, float, float]:
    """Worst |error|, rms error, coverage of +-1 sd and +-2 sd, and the median reported sd."""
    ok = np.isfinite(err) & np.isfinite(sd)
    if not ok.any():
        return (math.nan,) * 5
    e, s = np.abs(err[ok]), sd[ok]
    return (float(e.max()), float(np.sqrt(np.mean(e ** 2))), float(np.mean(e <= s)), float(np.mean(e <= 2 * s)),
            float(np.median(s)))


def sweep(seeds: int, rows: list[tuple[str, list[Case]]] | None = None, title: str | None = None) -> dict[str, object]:
    """The sweep's rows (default: ``sweep_cases(seeds)`` at the default settings) with their statistics."""
    print(title or f"sweep: rows of {seeds} probes (Fn 10 N, 30 mm at 10 mm/s, 1 s tares); errors are "
          "|estimate - truth|; cov1/cov2: fraction within 1/2 reported sd")
    print(f"{'mu_s mu_k sensor noise':<22} | {'static: max':>11} {'rms':>7} {'cov1':>5} {'cov2':>5} {'sd':>7} | "
          f"{'kinetic: max':>12} {'rms':>7} {'cov1':>5} {'cov2':>5} {'se':>7} | flagged")
    summary: dict[str, list[float]] = {}
    all_s, all_k = [], []
    for name, cases in (rows if rows is not None else sweep_cases(seeds)):
        es, ss, ek, sk, nflag, why = [], [], [], [], 0, set()
        for c in cases:
            g = generate(c)
            r = extract_friction(g.data, g.config, g.target, force=True)
            es.append(r.mu_static - c.mu_s)
            ss.append(r.mu_static_sd)
            ek.append(r.mu_kinetic - c.mu_k)
            sk.append(r.mu_kinetic_se)
            if not r.ok:
                nflag += 1
                why.add(r.flags.name or "?")
        st = _stats(np.array(es), np.array(ss))
        kt = _stats(np.array(ek), np.array(sk))
        nan_s = int(np.sum(~np.isfinite(es)))
        all_s.append(np.array([es, ss]))
        all_k.append(np.array([ek, sk]))
        key = name.split()[2] + " " + name.split()[3]
        worst = summary.setdefault(key, [0.0, 0.0])
        worst[0] = max(worst[0], st[0] if nan_s == 0 else math.inf)
        worst[1] = max(worst[1], kt[0])
        extra = f" ({nan_s} static NaN)" if nan_s else ""
        print(f"{name:<22} | {st[0]:11.4f} {st[1]:7.4f} {st[2]:5.2f} {st[3]:5.2f} {st[4]:7.4f} | {kt[0]:12.4f} "
              f"{kt[1]:7.4f} {kt[2]:5.2f} {kt[3]:5.2f} {kt[4]:7.4f} | {nflag}/{len(cases)} {','.join(sorted(why))}{extra}")
    s = np.hstack(all_s)
    k = np.hstack(all_k)
    cs, ck = _stats(s[0], s[1]), _stats(k[0], k[1])
    print(f"overall coverage: static {cs[2]:.3f} / {cs[3]:.3f}, kinetic {ck[2]:.3f} / {ck[3]:.3f} (goal 0.68 / 0.95)")
    for key, (ws, wk) in summary.items():
        print(f"worst over {key:>8} N: static {ws:.4f}, kinetic {wk:.4f}")
    return {"worst": summary, "coverage_static": cs[2:4], "coverage_kinetic": ck[2:4]}


#: the issue's goals by noise level (worst of 20): static 0.02 up to 0.5 N, 0.05 at 1.5 N; kinetic 0.01
GOALS = {0.05: (0.02, 0.01), 0.5: (0.02, 0.01), 1.5: (0.05, 0.01)}


def recommended_rows(seeds: int) -> list[tuple[str, list[Case]]]:
    """The sweep's rows above 0.05 N, each at the drag speed and tare length that
    :func:`probe.precision.recommend` gives for the row's noise and rate and its goals (the force
    stays 10 N), chosen without knowing the surface (the default envelope). Where the model
    predicts that no setting meets the goals, the closest one (labelled so)."""
    import dataclasses

    from probe.config import ProbeConfig
    from probe.precision import Goals, recommend

    out = []
    for name, cases in sweep_cases(seeds):
        c0 = cases[0]
        if c0.noise_n < 0.5:
            continue
        rec = recommend(c0.noise_n, c0.rate_hz, ProbeConfig(), Goals(*GOALS[c0.noise_n]))
        cfg_v = rec.overrides.get("drag.speed_mm_s", 10.0)
        cfg_t = rec.overrides.get("tare.duration_s", 1.0)
        # "closest": the model predicts no setting of its grid meets the goals (the nearest one is run)
        label = f"{name} @{cfg_v:g}mm/s {cfg_t:g}s{'' if rec.met else ' closest'}"
        out.append((label, [dataclasses.replace(c, speed_mm_s=cfg_v, tare_s=cfg_t) for c in cases]))
    return out


def adversarial(seeds: int) -> dict[str, tuple[int, int]]:
    print(f"adversarial cases ({seeds} probes each): flagged with the expected flag / probes")
    out = {}
    for name, expect, cases in adversarial_cases(seeds):
        hit, other = 0, []
        for c in cases:
            g = generate(c)
            r = extract_friction(g.data, g.config, g.target)
            want = getattr(QualityFlag, expect, None)
            if want is not None and r.flags & want:
                hit += 1
            else:
                other.append(f"{r.flags.name or 'OK'}" + (f" mu_s {r.mu_static:.3f}" if r.measurement is not None else ""))
        out[name] = (hit, len(cases))
        print(f"  {name:<24} expect {expect:<22} {hit:>2}/{len(cases)}"
              + (f"   missed: {'; '.join(other)}" if other else ""))
    return out


def figure(path: Path) -> None:
    """docs/img/friction_conventions.png: the force conventions (side view) and two extractions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from frictiongen import Case
    from probe.friction import Phase

    fig = plt.figure(figsize=(13, 8.5))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.0, 1.25))
    ax = fig.add_subplot(grid[:, 0])
    ax.set_title("Conventions (side view, base frame)")
    ax.plot([-1, 3], [0, 0], color="0.3", lw=3)
    ax.fill_between([-1, 3], [0, 0], [-0.4, -0.4], color="0.85")
    ax.add_patch(plt.Rectangle((0.75, 0.05), 0.5, 1.2, fc="#cfe3f3", ec="k"))
    ax.add_patch(plt.Rectangle((0.7, 1.25), 0.6, 0.15, fc="#f3d9a8", ec="k"))
    ax.text(1.35, 1.3, "F/T sensor", va="center")

    def arrow(x, y, dx, dy, text, c, **kw):
        ax.annotate("", (x + dx, y + dy), (x, y), arrowprops=dict(arrowstyle="-|>", color=c, lw=2.2))
        ax.text(x + dx + kw.pop("tx", 0.05), y + dy + kw.pop("ty", 0.0), text, color=c, **kw)

    arrow(0.88, 0.05, 0.0, 0.8, "", "C0")
    ax.text(-0.95, 0.75, "Fn n: surface on the tool\n(pressing: f . n > 0)", color="C0")
    arrow(0.8, 0.02, -1.0, 0.0, "", "C3")
    ax.text(-0.95, 0.15, "friction on the tool\n(-t1: against the drag)", color="C3")
    arrow(1.12, 0.9, 0.0, -0.55, "", "C2")
    ax.text(1.35, 0.45, "m g: the tool's weight\n(-z), in the raw wrench", color="C2")
    arrow(1.6, 1.05, 0.8, 0.0, "drag t1", "k")
    # sensor axes, turned against the tool axes by R(tool.sensor_rotvec_rad)
    for ang, lab in ((0.0, "tool x"), (35.0, "sensor x")):
        a = np.radians(ang)
        ax.annotate("", (-0.45 + 0.55 * np.cos(a), 1.55 + 0.55 * np.sin(a)), (-0.45, 1.55),
                    arrowprops=dict(arrowstyle="-|>", color="0.2" if ang == 0 else "C1", lw=1.5))
        ax.text(-0.45 + 0.6 * np.cos(a), 1.55 + 0.6 * np.sin(a), lab, color="0.2" if ang == 0 else "C1")
    ax.text(-0.95, -0.95,
            "raw wrench  w = R_s(t)^T (f_contact + m g) + bias(t) + noise   (force ON the tool, sensor axes)\n"
            "R_s(t) = R_base_tool(t) @ R(tool.sensor_rotvec_rad)   (sensor axes -> tool -> base; 'base': R_s = I)\n"
            "compensation: f = R_s (w - R_s^T m g - bias),  bias from the tare windows (interpolated: drift)\n"
            "wrench_status: one WrenchStatus per wrench sample (0 = OK), aligned with the wrench",
            fontsize=7.2, family="monospace", va="top")
    ax.set_xlim(-1, 3)
    ax.set_ylim(-1.2, 2.1)
    ax.set_aspect("equal")
    ax.axis("off")

    for k, (title, case) in enumerate((
            ("hard trace: Fn 4 % at 6 Hz, 0.5 N noise, stiff tip", Case(0.7, 0.55, 0.5, seed=3, fn_fluct=0.04,
                                                                         fn_fluct_hz=6.0, kt_n_m=1200.0)),
            ("contact lost over 8 mm: flagged, reloading not steady", Case(0.5, 0.4, 0.05, seed=7, kt_n_m=1500.0,
                                                                          contact_loss_mm=(12.0, 8.0))))):
        g = generate(case)
        r = extract_friction(g.data, g.config, g.target, force=True)
        a2 = fig.add_subplot(grid[k, 1])
        d = (r.phase != Phase.OUTSIDE) | ((r.t_ns >= g.data.drag_window_ns[0]) & (r.t_ns <= g.data.drag_window_ns[1]))
        m = r.phase != Phase.OUTSIDE
        x = r.travel_m * 1e3
        a2.plot(x[d], np.where(m, r.ft_n, np.nan)[d], color="C3", lw=1, label="Ft (filtered), N")
        a2.plot(x[d], np.where(m, r.fn_n, np.nan)[d], color="C0", lw=1, label="Fn (filtered, where >= 5 N), N")
        for why in r.reasons:
            if why.startswith("contact_lost"):
                lo, hi = (float(v) for v in why.split(" over ")[1].split(" mm")[0].split(".."))
                a2.axvspan(lo, hi, color="C3", alpha=0.12, label="contact lost (flagged span)")
        st = r.phase == Phase.STEADY
        a2.fill_between(x, 0, 12, where=st, color="C2", alpha=0.12, step="mid", label="steady sliding")
        if np.isfinite(r.slip_onset_travel_m):
            a2.axvline(r.slip_onset_travel_m * 1e3, color="k", ls="--", lw=1)
            a2.text(r.slip_onset_travel_m * 1e3 + 0.3, 11, f"slip: mu_s {r.mu_static:.3f} +- {r.mu_static_sd:.3f}"
                    f" (true {case.mu_s})", fontsize=8)
        a2.text(0.3, 0.6, f"mu_k {r.mu_kinetic:.3f} +- {r.mu_kinetic_se:.3f} (true {case.mu_k});  flags: "
                f"{r.flags.name or 'OK'}", fontsize=8)
        a2.set_ylim(0, 12.5)
        a2.set_xlim(-0.5, 31)
        a2.set_title(title, fontsize=10)
        a2.set_xlabel("drag travel, mm")
        a2.legend(loc="center right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"figure written to {path}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--adv-seeds", type=int, default=10)
    ap.add_argument("--quick", action="store_true", help="1 seed a row, 1 per adversarial case (for the test)")
    ap.add_argument("--figure", type=Path, help="write the conventions figure (PNG) here and stop")
    args = ap.parse_args(argv)
    if args.figure:
        figure(args.figure)
        return 0
    seeds, adv = (1, 1) if args.quick else (args.seeds, args.adv_seeds)
    t0 = time.perf_counter()
    sweep(seeds)
    sweep(seeds, recommended_rows(seeds),
          f"the same rows at the settings probe.precision.recommend gives for their noise, rate and goals "
          f"(static {GOALS[0.5][0]:g} at 0.5 N, {GOALS[1.5][0]:g} at 1.5 N; kinetic {GOALS[0.5][1]:g}; {seeds} probes a row):")
    adversarial(adv)
    print(f"wall {time.perf_counter() - t0:.1f} s (measured under load: timing only, figures are not timings)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

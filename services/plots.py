"""PNG plots of a run's output folder (``summary.json`` + ``timeseries.npz``).

:func:`write_plots` writes, with matplotlib's Agg backend (no display needed):

==========================  ===============================================================
``fig7_pose_error.png``     object position [mm] and orientation [mrad] error vs time (paper Fig. 7)
``fig8_quality.png``        grasp quality Q with the gaits shaded, and one typical gait zoomed
                            with Q̇* of the gait LP (paper Fig. 8)
``fig9_disturbance.png``    position error around the push / with the mass error (Fig. 9);
                            only when a push or a mass error was applied
``rotation.png``            object rotation about z vs the desired rotation
``gait_timeline.png``       per finger: in contact, gaiting, aborted gaits; lost-grasp periods
``joint_angles.png``        the 12 joint angles against their limits (4 fingers × 3 joints)
``contact_forces.png``      measured fingertip normal forces and the QP's |f*| per finger
``tick_time.png``           histogram of the controller's compute time per tick, p50/p99
==========================  ===============================================================

All times are the run's simulated time [s]. Series are as recorded by
:class:`stack.experiment.Recorder`; a series missing from an older folder skips its plot.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Controller mode codes (stack.controller.Mode) used here.
MODE_GAIT, MODE_LOST = 2, 3
#: gait_event code of an aborted gait (stack.controller.GAIT_EVENTS).
EVENT_ABORT = 3
FINGER_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple")
DPI = 110


@dataclass(frozen=True)
class Plot:
    """One written plot."""

    name: str
    title: str
    path: Path


@dataclass(frozen=True)
class Gait:
    """One gait: ``finger`` gaited from ``t0`` to ``t1`` [s] (tick indices ``i0..i1``)."""

    finger: int
    i0: int
    i1: int
    t0: float
    t1: float
    aborted: bool
    finished: bool


def load_run(run_dir: Path) -> tuple[dict, dict]:
    """``(summary, series)`` of an output folder."""
    run_dir = Path(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    with np.load(run_dir / "timeseries.npz") as z:
        series = {k: z[k] for k in z.files}
    return summary, series


def load_spec(run_dir: Path) -> dict:
    """``spec.json`` of the folder (written by ``fingergait run``/``demo``), or ``{}`` when
    there is none (a plant's folder); a spec.json that is not a JSON object is a
    ValueError naming the file."""
    p = Path(run_dir) / "spec.json"
    try:
        text = p.read_text()
    except FileNotFoundError:
        return {}
    try:
        spec = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not valid JSON ({exc}); rewrite it (fingergait run / demo) or remove it") from None
    if not isinstance(spec, dict):
        raise ValueError(f"{p}: expected a JSON object, got {type(spec).__name__}; rewrite it or remove it")
    return spec


def gaits(s: dict) -> list[Gait]:
    """The gaits of a run: maximal stretches of ticks in gait mode with one breaking finger."""
    t = s["t"]
    mode = s["mode"]
    brk = s.get("breaking", np.full(len(t), -1))
    ev = s.get("gait_event", np.zeros(len(t), int))
    on = mode == MODE_GAIT
    out: list[Gait] = []
    i, n = 0, len(t)
    while i < n:
        if not on[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and on[j + 1] and brk[j + 1] == brk[i]:
            j += 1
        aborted = bool((ev[i:min(j + 2, n)] == EVENT_ABORT).any())
        out.append(Gait(int(brk[i]), i, j, float(t[i]), float(t[j]), aborted, finished=j + 1 < n))
        i = j + 1
    return out


def disturbance_window(summary: dict, spec: dict) -> tuple[float, float] | None:
    """``(start, duration)`` [s] of the push, or None when there was none."""
    fn = float(summary.get("disturbance_n", spec.get("disturbance_n", 0.0)) or 0.0)
    if fn <= 0:
        return None
    at = summary.get("disturbance_at_s", summary.get("disturbance_at", spec.get("disturbance_at", 10.0)))
    dur = summary.get("disturbance_duration_s",
                      summary.get("disturbance_duration", spec.get("disturbance_duration", 1.0)))
    return float(at), float(dur)


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _run_label(summary: dict) -> str:
    parts = [str(summary.get("object", "?")), f"solver {summary.get('solver', '?')}",
             "gaits" if summary.get("gaits", True) else "no gaits"]
    if summary.get("mass_error"):
        parts.append(f"mass error {100 * summary['mass_error']:+.0f} %")
    if summary.get("disturbance_n"):
        parts.append(f"push {summary['disturbance_n']:g} N")
    if summary.get("transport", {}).get("mode"):
        parts.append(summary["transport"]["mode"])
    return ", ".join(parts)


def _shade_gaits(ax, gs: list[Gait], label: bool = True, alpha: float = 0.12) -> None:
    done = set()
    for g in sorted(gs, key=lambda g: (g.finger, g.t0)):
        c = FINGER_COLOURS[g.finger % 4] if g.finger >= 0 else "grey"
        lab = f"gait f{g.finger}" if label and g.finger not in done else None
        done.add(g.finger)
        ax.axvspan(g.t0, g.t1, color=c, alpha=alpha, lw=0, label=lab)


def _mark_settle(ax, summary: dict) -> None:
    for key, text, dy in (("grasp_s", "grasp", -10), ("settle_s", "settled", -20)):
        v = summary.get(key)
        if v is not None and math.isfinite(v):
            ax.axvline(v, color="k", ls=":", lw=0.8)
            ax.annotate(text, (v, 1.0), xycoords=("data", "axes fraction"), xytext=(2, dy),
                        textcoords="offset points", fontsize=7)


def _headroom(ax, frac: float = 0.25) -> None:
    """Room above the data for the legend."""
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + frac * (hi - lo))


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    _plt().close(fig)
    return path


def plot_pose_error(summary: dict, s: dict, path: Path) -> Path:
    """Paper Fig. 7: object position and orientation error vs time."""
    plt = _plt()
    t, e = s["t"], s["pose_error"]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    gs = gaits(s)
    for ax, sl, scale, unit, names in ((a1, slice(0, 3), 1e3, "mm", ("x", "y", "z")),
                                       (a2, slice(3, 6), 1e3, "mrad", ("about x", "about y", "about z"))):
        _shade_gaits(ax, gs, label=False, alpha=0.07)
        comp = e[:, sl] * scale
        for k, nm in enumerate(names):
            ax.plot(t, comp[:, k], lw=0.8, label=nm)
        ax.plot(t, np.linalg.norm(comp, axis=1), color="k", lw=1.0, label="norm")
        ax.axhline(0, color="grey", lw=0.5)
        ax.grid(alpha=0.3)
        _headroom(ax)
        ax.legend(loc="upper right", fontsize=8, ncol=4)
        _mark_settle(ax, summary)
    a1.set_ylabel("position error [mm]")
    a2.set_ylabel("orientation error [mrad]\n(rotation vector)")
    a2.set_xlabel("time [s]")
    a1.set_title(f"Object pose error x_o − x_des (Fig. 7) — {_run_label(summary)}; gaits shaded", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def typical_gait(gs: list[Gait]) -> Gait | None:
    """A completed, not aborted gait of median length from the middle half of the run."""
    ok = [g for g in gs if g.finished and not g.aborted and g.i1 > g.i0]
    if not ok:
        return gs[0] if gs else None
    mid = ok[len(ok) // 4: max(len(ok) // 4 + 1, 3 * len(ok) // 4)]
    mid = sorted(mid, key=lambda g: g.t1 - g.t0)
    return mid[len(mid) // 2]


def plot_quality(summary: dict, s: dict, path: Path) -> Path:
    """Paper Fig. 8: Q through the gaits and a zoom on one gait with Q̇* of the LP."""
    plt = _plt()
    t, Q = s["t"], s["Q"]
    rate = s.get("qdot_rate", np.full(len(t), np.nan))
    gs = gaits(s)
    g = typical_gait(gs)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6.5), gridspec_kw={"height_ratios": [1.1, 1]})
    _shade_gaits(a1, gs)
    a1.plot(t, Q * 1e3, color="k", lw=0.9, label="Q")
    _headroom(a1, 0.15)
    a1.set_ylabel("grasp quality Q [×10⁻³]")
    a1.set_xlabel("time [s]")
    a1.grid(alpha=0.3)
    a1.legend(loc="upper right", fontsize=8, ncol=5)
    a1.set_title(f"Grasp quality through the gaits (Fig. 8) — {_run_label(summary)}: "
                 f"{len(gs)} gaits", fontsize=10)
    if g is not None:
        a1.axvspan(g.t0, g.t1, fill=False, ec="red", lw=1.2)
        pad = max(0.15, 0.25 * (g.t1 - g.t0))
        w = (t >= g.t0 - pad) & (t <= g.t1 + pad)
        a2.axvspan(g.t0, g.t1, color=FINGER_COLOURS[g.finger % 4], alpha=0.12, lw=0)
        a2.plot(t[w], Q[w] * 1e3, color="k", lw=1.2, label="Q (left)")
        a2.set_ylabel("Q [×10⁻³]")
        a2.set_xlabel("time [s]")
        a2.grid(alpha=0.3)
        b = a2.twinx()
        b.plot(t[w], rate[w] * 1e3, color="tab:red", lw=1.2, label="Q̇* of the gait LP (right)")
        b.axhline(0, color="tab:red", lw=0.6, ls="--")
        b.set_ylabel("Q̇* [×10⁻³ 1/s]", color="tab:red")
        b.tick_params(axis="y", colors="tab:red")
        inside = (t >= g.t0) & (t <= g.t1) & np.isfinite(rate)
        frac = float((rate[inside] > 0).mean()) if inside.any() else float("nan")
        dq = (Q[g.i1] - Q[g.i0]) if np.isfinite(Q[g.i1]) and np.isfinite(Q[g.i0]) else float("nan")
        a2.set_title(f"Zoom: finger f{g.finger} gaits {g.t0:.2f}–{g.t1:.2f} s; Q̇* > 0 on {100 * frac:.0f} % of "
                     f"its ticks, ΔQ = {dq * 1e3:+.3f}×10⁻³", fontsize=10)
        h1, l1 = a2.get_legend_handles_labels()
        h2, l2 = b.get_legend_handles_labels()
        a2.legend(h1 + h2, l1 + l2, loc="lower right", fontsize=8)
    else:
        a2.text(0.5, 0.5, "no gait in this run", ha="center", va="center", transform=a2.transAxes)
        a2.set_axis_off()
    fig.tight_layout()
    return _save(fig, path)


def plot_disturbance(summary: dict, s: dict, spec: dict, path: Path) -> Path | None:
    """Paper Fig. 9: position error around the push (or through the run with a mass error)."""
    from stack.experiment import direction_label

    push = disturbance_window(summary, spec)
    mass_error = float(summary.get("mass_error", 0.0) or 0.0)
    if push is None and mass_error == 0.0:
        return None
    plt = _plt()
    t, e = s["t"], s["pose_error"]
    if push is not None:
        at, dur = push
        w = (t >= at - 1.5) & (t <= at + dur + 4.0)
    else:
        w = np.isfinite(e[:, 0])
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for ax, sl, unit, names in ((a1, slice(0, 3), "mm", "xyz"), (a2, slice(3, 6), "mrad", "xyz")):
        comp = e[w, sl] * 1e3
        for k, nm in enumerate(names):
            ax.plot(t[w], comp[:, k], lw=0.9, label=nm if sl.start == 0 else f"about {nm}")
        ax.plot(t[w], np.linalg.norm(comp, axis=1), color="k", lw=1.0, label="norm")
        if push is not None:
            ax.axvspan(push[0], push[0] + push[1], color="red", alpha=0.12, lw=0,
                       label=f"push {summary.get('disturbance_n', 0):g} N along "
                             f"{direction_label(summary.get('disturbance_direction'))}")
        ax.axhline(0, color="grey", lw=0.5)
        ax.grid(alpha=0.3)
        _headroom(ax)
        ax.legend(loc="upper right", fontsize=8, ncol=5)
    a1.set_ylabel("position error [mm]")
    a2.set_ylabel("orientation error [mrad]")
    a2.set_xlabel("time [s]")
    what = []
    if push is not None:
        what.append(f"push {summary.get('disturbance_n', 0):g} N along "
                    f"{direction_label(summary.get('disturbance_direction'))} at {push[0]:g} s for {push[1]:g} s")
    if mass_error:
        what.append(f"mass belief off by {100 * mass_error:+.0f} %")
    a1.set_title(f"Disturbance response (Fig. 9): {', '.join(what)} — {summary.get('object', '?')}", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_rotation(summary: dict, s: dict, path: Path) -> Path:
    plt = _plt()
    t = s["t"]
    fig, ax = plt.subplots(figsize=(9, 4))
    _shade_gaits(ax, gaits(s), label=False, alpha=0.07)
    if "des_yaw" in s:
        ax.plot(t, s["des_yaw"], color="grey", lw=2.5, alpha=0.6, label="desired")
    ax.plot(t, s["object_yaw"], color="k", lw=1.0, label="object (measured, unwrapped)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("rotation about z [rad]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"Object rotation — {_run_label(summary)}: {summary.get('rotation_rad', float('nan')):.2f} rad"
                 + (", dropped" if summary.get("dropped") else ""), fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_gait_timeline(summary: dict, s: dict, path: Path) -> Path:
    plt = _plt()
    t = s["t"]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.002
    fig, ax = plt.subplots(figsize=(9, 3.2))
    fn = s["normal_force"]
    for k in range(4):
        c = fn[:, k] > 0
        starts = np.flatnonzero(c & ~np.r_[False, c[:-1]])
        ends = np.flatnonzero(c & ~np.r_[c[1:], False])
        ax.broken_barh([(t[a], t[b] - t[a] + dt) for a, b in zip(starts, ends)], (k - 0.15, 0.3),
                       color="lightgrey", label="in contact" if k == 0 else None)
    gs = gaits(s)
    for g in gs:
        if g.finger < 0:
            continue
        ax.broken_barh([(g.t0, g.t1 - g.t0 + dt)], (g.finger - 0.35, 0.7), color=FINGER_COLOURS[g.finger % 4])
        if g.aborted:
            ax.plot(g.t1, g.finger, "rx", ms=7)
    lost = s["mode"] == MODE_LOST
    if lost.any():
        starts = np.flatnonzero(lost & ~np.r_[False, lost[:-1]])
        ends = np.flatnonzero(lost & ~np.r_[lost[1:], False])
        for j, (a, b) in enumerate(zip(starts, ends)):
            ax.axvspan(t[a], t[b] + dt, color="red", alpha=0.15, lw=0, label="grasp lost" if j == 0 else None)
    ax.set_yticks(range(4), [f"f{k}" for k in range(4)])
    ax.set_ylim(-0.6, 3.6)
    ax.invert_yaxis()
    ax.set_xlabel("time [s]")
    ax.set_ylabel("finger")
    ax.grid(axis="x", alpha=0.3)
    n_abort = sum(g.aborted for g in gs)
    ax.set_title(f"Gait timeline: coloured = finger gaits ({len(gs)} gaits, {n_abort} aborted ×), "
                 "grey = in contact", fontsize=10)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_joint_angles(summary: dict, s: dict, path: Path) -> Path:
    from stack.model import HandModel

    plt = _plt()
    model = HandModel()
    lo, hi = np.degrees(model.q_min), np.degrees(model.q_max)
    t, q = s["t"], np.degrees(s["q"])
    fig, axes = plt.subplots(4, 3, figsize=(10, 8), sharex=True)
    names = ("J1 flexion", "J2 abduction", "J3 distal flexion")
    for k in range(4):
        for j in range(3):
            i = 3 * k + j
            ax = axes[k, j]
            ax.plot(t, q[:, i], color=FINGER_COLOURS[k], lw=0.8)
            ax.axhline(lo[i], color="red", ls="--", lw=0.8)
            ax.axhline(hi[i], color="red", ls="--", lw=0.8)
            span = hi[i] - lo[i]
            ax.set_ylim(lo[i] - 0.08 * span, hi[i] + 0.08 * span)
            ax.grid(alpha=0.3)
            margin = min(np.nanmin(q[:, i] - lo[i]), np.nanmin(hi[i] - q[:, i]))
            ax.set_title(f"f{k} {names[j]} (margin {margin:.0f}°)", fontsize=8)
            if j == 0:
                ax.set_ylabel("angle [deg]")
            if k == 3:
                ax.set_xlabel("time [s]")
    fig.suptitle(f"Joint angles and limits (dashed) — {_run_label(summary)}", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_contact_forces(summary: dict, s: dict, path: Path) -> Path:
    plt = _plt()
    t, fn = s["t"], s["normal_force"]
    fq = s.get("forces")
    gs = gaits(s)
    top = np.nanpercentile(fn, 99.9) if np.isfinite(fn).any() else 1.0
    if fq is not None:
        mag = np.linalg.norm(fq.reshape(len(t), 4, 3), axis=2)
        top = max(top, np.nanpercentile(mag, 99.9))
    fig, axes = plt.subplots(4, 1, figsize=(9, 7), sharex=True)
    for k, ax in enumerate(axes):
        _shade_gaits(ax, [g for g in gs if g.finger == k], label=False, alpha=0.15)
        ax.plot(t, fn[:, k], color=FINGER_COLOURS[k], lw=0.8, label="measured normal force")
        if fq is not None:
            ax.plot(t, mag[:, k], color="k", lw=0.6, ls="--", alpha=0.7, label="|f*| of the force QP")
        ax.set_ylim(0, 1.15 * top + 1e-9)
        ax.set_ylabel(f"f{k} [N]")
        ax.grid(alpha=0.3)
        clipped = int((fn[:, k] > 1.15 * top).sum())
        if clipped:
            ax.annotate(f"{clipped} ticks above the axis (max {np.nanmax(fn[:, k]):.1f} N)", (0.01, 0.85),
                        xycoords="axes fraction", fontsize=7)
    axes[0].legend(loc="upper right", fontsize=8, ncol=2)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(f"Fingertip contact forces (this finger's gaits shaded) — {_run_label(summary)}",
                      fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_tick_time(summary: dict, s: dict, path: Path) -> Path:
    plt = _plt()
    us = s["tick_s"] * 1e6
    us = us[np.isfinite(us) & (us > 0)]
    cpu = s["tick_cpu_s"] * 1e6 if "tick_cpu_s" in s else np.zeros(0)
    cpu = cpu[np.isfinite(cpu) & (cpu > 0)]
    fig, ax = plt.subplots(figsize=(8, 4))
    if us.size:
        both = np.concatenate([us, cpu])
        bins = np.geomspace(both.min(), both.max() * 1.001, 80)
        ax.hist(us, bins=bins, color="tab:blue", alpha=0.8, label="wall clock")
        if cpu.size:
            ax.hist(cpu, bins=bins, histtype="step", color="tab:orange", lw=1.2,
                    label=f"CPU time of the thread (p99 {np.percentile(cpu, 99):.0f} µs)")
            ax.legend(loc="lower left", fontsize=8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        p50, p99 = np.percentile(us, [50, 99])
        for v, name, c in ((p50, "p50", "k"), (p99, "p99", "tab:red")):
            ax.axvline(v, color=c, lw=1.2)
            ax.annotate(f"{name} {v:.0f} µs", (v, 0.95), xycoords=("data", "axes fraction"), xytext=(3, 0),
                        textcoords="offset points", color=c, fontsize=8, va="top")
        t = s["t"]
        if len(t) > 1:
            period = float(np.median(np.diff(t))) * 1e6
            ax.axvline(period, color="tab:green", ls="--", lw=1.0)
            over = float((us > period).mean())
            ax.annotate(f"control period {period / 1e3:g} ms\n({100 * over:.2f} % of ticks longer)", (period, 0.7),
                        xycoords=("data", "axes fraction"), xytext=(3, 0), textcoords="offset points",
                        color="tab:green", fontsize=8, va="top")
        ax.set_title(f"Controller compute time per tick ({us.size} ticks, max {us.max() / 1e3:.1f} ms) — "
                     f"solver {summary.get('solver', '?')}", fontsize=10)
    ax.set_xlabel("compute time per tick [µs] (log)")
    ax.set_ylabel("ticks (log)")
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return _save(fig, path)


#: (file name, title) of every plot, in report order.
PLOTS = (
    ("fig7_pose_error.png", "Object position and orientation error (Fig. 7)"),
    ("fig8_quality.png", "Grasp quality Q and Q̇* through the gaits (Fig. 8)"),
    ("fig9_disturbance.png", "Disturbance / mass-error response (Fig. 9)"),
    ("rotation.png", "Object rotation"),
    ("gait_timeline.png", "Gait timeline"),
    ("joint_angles.png", "Joint angles and limits"),
    ("contact_forces.png", "Contact forces"),
    ("tick_time.png", "Controller compute time"),
)


def write_plots(run_dir: Path) -> list[Plot]:
    """Write the plots of the output folder ``run_dir`` into it; returns what was written."""
    run_dir = Path(run_dir)
    summary, s = load_run(run_dir)
    spec = load_spec(run_dir)
    out: list[Plot] = []
    if len(s.get("t", ())) < 2:
        return out
    titles = dict(PLOTS)
    makers = {
        "fig7_pose_error.png": lambda p: plot_pose_error(summary, s, p) if "pose_error" in s else None,
        "fig8_quality.png": lambda p: plot_quality(summary, s, p) if "Q" in s else None,
        "fig9_disturbance.png": lambda p: plot_disturbance(summary, s, spec, p) if "pose_error" in s else None,
        "rotation.png": lambda p: plot_rotation(summary, s, p),
        "gait_timeline.png": lambda p: plot_gait_timeline(summary, s, p),
        "joint_angles.png": lambda p: plot_joint_angles(summary, s, p),
        "contact_forces.png": lambda p: plot_contact_forces(summary, s, p),
        "tick_time.png": lambda p: plot_tick_time(summary, s, p) if "tick_s" in s else None,
    }
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN stretches (before the grasp)
        for name, _ in PLOTS:
            path = run_dir / name
            if path.exists():
                path.unlink()  # never leave a previous run's plot behind
            written = makers[name](path)
            if written is not None:
                out.append(Plot(name, titles[name], Path(written)))
    return out

"""The timing record of a run (issue 7): what each node measured per period, merged.

Rig node (virtual_rig/node.py, `RigTiming`, written to OUT/rig_timing.npz), per period k,
all on CLOCK_MONOTONIC:
  deadline      the period's scheduled start (real-time pacing: t_0 + k T)
  start         when the rig began the period (after integrating the last one)
  sensor_sent   when the period's last sensor frame left
  command_recv  when the command set answering period k was complete (NaN: none in time)
  overruns      how often the rig's own work overran a whole period and the schedule was
                re-anchored at "now" (no burst of catch-up periods)
Controller node (OUT/results.npz, `t_sensor_rx`, `t_command_tx`, `compute_s`):
  t_sensor_rx   when the frame completing period k's sensor set came out of recv()
  t_command_tx  when the period's encoded command frames were handed to the first send()
                (so command_transport = the send calls + the bus + the rig's receive)
  compute_s     decode of the completing frame + law step + command encode

CLOCK_MONOTONIC is one clock for every process of a host (network namespaces do not
change it), so rig and controller stamps compare directly when both nodes run on one
machine; the round-trip figure (command_recv - sensor_sent) is taken on the rig alone
and holds across machines too.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

PCTS = (50, 99, 99.9)


def stats_us(x: np.ndarray) -> dict:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if not len(x):
        return {"n": 0}
    out = {f"p{p:g}": float(np.percentile(x, p) * 1e6) for p in PCTS}
    out.update({"max": float(x.max() * 1e6), "mean": float(x.mean() * 1e6), "n": int(len(x))})
    return out


def merge(rig: dict, ctrl: dict, period_s: float, skip_s: float = 0.1) -> dict:
    """Per-period series keyed like the summary, from the two nodes' records. The first
    `skip_s` (start-up: page faults, caches, the warm-up before gc.freeze) is left out of
    the statistics and counted."""
    n = len(rig["sensor_sent"])
    skip = min(n, int(round(skip_s / period_s)))
    k_ctrl = np.round(np.asarray(ctrl["t"]) / period_s).astype(int) if len(ctrl.get("t", [])) else np.zeros(0, int)
    rx = np.full(n, np.nan)
    tx = np.full(n, np.nan)
    comp = np.full(n, np.nan)
    ok = (k_ctrl >= 0) & (k_ctrl < n)
    if "t_sensor_rx" in ctrl and len(ctrl["t_sensor_rx"]) == len(k_ctrl):
        rx[k_ctrl[ok]] = np.asarray(ctrl["t_sensor_rx"])[ok]
        tx[k_ctrl[ok]] = np.asarray(ctrl["t_command_tx"])[ok]
    if len(ctrl.get("compute_s", [])) == len(k_ctrl):
        comp[k_ctrl[ok]] = np.asarray(ctrl["compute_s"])[ok]
    series = {
        "round_trip": rig["command_recv"] - rig["sensor_sent"],     # sensor sent -> command complete (rig)
        "sensor_transport": rx - rig["sensor_sent"],                 # rig send -> controller recv
        "controller": tx - rx,                                       # recv -> answer ready to send
        "command_transport": rig["command_recv"] - tx,               # controller send -> rig complete
        "compute": comp,
        "wake_late": rig["start"] - rig["deadline"],                 # rig's period start after its deadline
    }
    return {"series": series, "skip": skip, "n": n}


def in_stall(rig: dict, ctrl: dict, period_s: float) -> np.ndarray:
    """Per period: True where a stall measured by either node (drivers/realtime.py StallMeter:
    the node was provably not running) overlaps [deadline, deadline + 2 T] of the period (its
    own period and the one its command must arrive in). A miss there is the machine's, not the
    loop's; it is still a miss and counted, only apart."""
    dl = np.asarray(rig.get("deadline", []), dtype=float)
    out = np.zeros(len(dl), dtype=bool)
    parts = [np.asarray(d.get("stall_intervals", np.zeros((0, 2))), dtype=float).reshape(-1, 2)
             for d in (rig, ctrl)]
    iv = np.concatenate(parts) if parts else np.zeros((0, 2))
    if not len(dl) or not len(iv):
        return out
    order = np.argsort(iv[:, 0])
    a, b = iv[order, 0], np.maximum.accumulate(iv[order, 1])
    # period k covers [dl_k, dl_k + 2T]; it overlaps a stall [a, b] iff a < dl_k + 2T and b > dl_k
    j = np.searchsorted(a, dl + 2 * period_s, side="left") - 1     # last stall starting before the end
    ok = j >= 0
    out[ok] = b[j[ok]] > dl[ok]
    return out


def timing_summary(rig: dict, ctrl: dict, period_s: float, pacing: str) -> dict:
    m = merge(rig, ctrl, period_s)
    s, skip, n = m["series"], m["skip"], m["n"]
    missed = ~np.isfinite(rig["command_recv"][skip:])
    late = s["wake_late"][skip:] > 0.5 * period_s
    stalled = in_stall(rig, ctrl, period_s)[skip:] if "deadline" in rig else np.zeros(len(missed), bool)
    clean = ~stalled
    out = {"pacing": pacing, "periods": n, "skipped_start_periods": skip,
           "deadline_miss_rate": float(missed.mean()) if len(missed) else None,
           "deadline_misses": int(missed.sum()),
           "stall_periods": int(stalled.sum()),
           "deadline_misses_in_stalls": int((missed & stalled).sum()),
           "deadline_misses_outside_stalls": int((missed & clean).sum()),
           "deadline_miss_rate_outside_stalls": (float((missed & clean).sum() / clean.sum())
                                                 if clean.sum() else None),
           "round_trip_outside_stalls_us": stats_us(s["round_trip"][skip:][clean]),
           "late_period_starts": int(late.sum()),
           "rig_overruns": int(rig.get("overruns", 0)),
           "note": "us; percentiles over the periods after the first skipped_start_periods; a deadline "
                   "miss is a period whose command set was not complete at the rig before the next "
                   "period began; *_in_stalls / *_outside_stalls split the periods by whether a stall "
                   "measured by either node (StallMeter) overlaps them (every miss is counted in "
                   "deadline_misses either way)"}
    for key, val in s.items():
        out[f"{key}_us"] = stats_us(val[skip:])
    return out


def plot_timing(path: Path, rig: dict, ctrl: dict, period_s: float, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = merge(rig, ctrl, period_s)
    s, skip = m["series"], m["skip"]
    keys = [("round_trip", "sensor sent -> command complete (rig)"), ("controller", "controller: recv -> answer ready"),
            ("compute", "law compute"), ("wake_late", "rig period start after deadline")]
    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.4))
    for ax, (key, label) in zip(axes, keys):
        x = s[key][skip:]
        x = x[np.isfinite(x)] * 1e6
        if len(x):
            hi = max(np.percentile(x, 99.9) * 1.2, 1.0)
            ax.hist(np.clip(x, None, hi), bins=80, color="C0", log=True)
            for p, c in zip(PCTS, ("C1", "C2", "C3")):
                ax.axvline(np.percentile(x, p), color=c, lw=0.8, label=f"p{p:g} {np.percentile(x, p):.0f} us")
            ax.legend(fontsize=7)
        ax.set_xlabel(f"{label} [us]", fontsize=8)
        ax.set_ylabel("periods")
        ax.grid(True, lw=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

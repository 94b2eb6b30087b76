"""The maglev rig (Ch.6) behind one `RigKind`: experiment loading (`kind: maglev`), the
controller core (gap + coil-current frames in, coil-voltage frame out), results, plots
(Figs. 6.2-6.6), sweep metrics and the monitor's view.

    name: maglev-zd1
    kind: maglev
    rig: rigs/maglev.yaml                       # true plant (virtual rig only)
    controller_file: controllers/maglev.yaml    # the controller's estimates M^, L^, R^, B^ + gains
    controller: maglev-psfb
    trajectory: {kind: zd1}                     # or zd2 (Sec. 6.4)
    run: {duration_s: 20, period_s: 0.001, ...}
    bus: {interface: auto}
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import ClassVar
from pathlib import Path

import numpy as np

from psfb_hil.controllers.maglev import (MaglevMeasurement, MaglevModel)
from psfb_hil.drivers.maglev import CurrentSensor, GapSensor, MaglevCodec, MaglevSensorAssembler, VoltageAmplifier
from psfb_hil.hil.control_core import ControllerCoreBase
from psfb_hil.hil.results import MaglevSummary
from psfb_hil.hil.rigs import MonitorView, RigKind
from psfb_hil.hil.supervisor import Limits
from psfb_hil.models.maglev import GapTrajectory
from psfb_hil.models.validate import as_float, no_extra_keys, require

SETTLED_AFTER_S = 5.0          # the issue's "after 5 s" figures


@dataclass(frozen=True)
class MaglevHardware:
    """The controller's view of the sensors and the amplifier (their data sheets)."""

    gap: GapSensor
    current: CurrentSensor
    amplifier: VoltageAmplifier

    @classmethod
    def from_dict(cls, d: dict, where: str = "hardware") -> "MaglevHardware":
        no_extra_keys(d, {"gap_lsb_m", "current_lsb_a", "supply_v", "voltage_lsb_v", "source"}, where)
        return cls(GapSensor(lsb_m=as_float(d.get("gap_lsb_m", 4e-7), f"{where}.gap_lsb_m", positive=True)),
                   CurrentSensor(lsb_a=as_float(d.get("current_lsb_a", 0.001), f"{where}.current_lsb_a",
                                                positive=True)),
                   VoltageAmplifier(supply_v=as_float(d.get("supply_v", 48.0), f"{where}.supply_v", positive=True),
                                    lsb_v=as_float(d.get("voltage_lsb_v", 0.005), f"{where}.voltage_lsb_v",
                                                   positive=True)))


class MaglevControllerCore(ControllerCoreBase):
    REC = ("t", "z", "z_d", "e", "e_f", "i_c", "u_d", "eta_u", "v", "v_requested")

    def __init__(self, law, codec: MaglevCodec, period_s: float, supervisor=None, step_limits=None):
        super().__init__(law, codec, MaglevSensorAssembler(codec), period_s, supervisor, step_limits)
        self.clamp_counts = np.zeros(1, dtype=int)
        self.gap_out_of_range = 0
        self._rec = np.zeros((0, len(self.REC)))          # one row per answered set, columns REC
        self._pos = np.zeros(1)
        self._got = (0.0, 0.0, 0, False)
        self._grow()

    @property
    def rec(self) -> dict[str, np.ndarray]:
        """The results arrays by name (column views, recorded rows and the free ones)."""
        return {k: self._rec[:, j] for j, k in enumerate(self.REC)}

    def _record_arrays(self) -> tuple:
        return (self._rec,)

    def _resize(self, cap: int) -> None:
        rec = np.zeros((cap, len(self.REC)))
        rec[:self._cap] = self._rec[:self._cap]
        self._rec, self._cap = rec, cap

    def _convert(self, k: int, measure: bool, now: float) -> None:
        self._got = self.assembler.values()          # the limits check is in _period (gap range first)

    def _period(self, counter: int, now: float):
        z, i_c, gap_range, i_sat = self._got
        t = self.k * self.T
        self.gap_out_of_range += gap_range != 0
        if gap_range != 0:
            self.sup.trip("position_range", f"gap sensor out of its range ({'below' if gap_range == 1 else 'above'})",
                          now, self.k)
        self._pos[0] = z
        self.sup.measurement(self.k, now, position=self._pos, position_name="gap z [m]")
        if self.sup.faulted:
            return None
        meas = MaglevMeasurement(t=t, z=z, i_c=i_c, gap_range=gap_range, i_saturated=i_sat)
        if self.k == 0:
            self.law.reset(meas)
        cmd = self.law.step(t, meas)
        if not self.sup.output([cmd.v], now, self.k):
            return None
        tm = cmd.terms
        return self._answer(counter, z, i_c, float(cmd.v), tm["z_d"], tm["e"], tm["e_f"], tm["u_d"], tm["eta_u"])

    def _zero(self, counter: int) -> list:
        z, i_c, _, _ = self._got
        nan = float("nan")
        zd = self.law.traj.eval(self.k * self.T)[0]
        return self._answer(counter, z, i_c, 0.0, zd, zd - z, nan, nan, nan)

    def _answer(self, counter: int, z: float, i_c: float, volts: float, z_d, e, e_f, u_d, eta_u) -> list:
        t = self.k * self.T
        frames, code, clamped = self.codec.encode_command(counter, volts)
        self.clamp_counts[0] += clamped
        r = self._row
        self._rec[r] = (t, z, z_d, e, e_f, i_c, u_d, eta_u, self.codec.amp.voltage(code)[0], volts)   # REC order
        self._row = r + 1
        return frames

    def results(self) -> dict[str, np.ndarray]:
        out = {k: self._rec[:self._row, j].copy() for j, k in enumerate(self.REC)}
        out.update(self.stamps())
        return out

    def summary(self) -> MaglevSummary:
        res = self.results()
        t, e = res["t"], res["e"]
        late = t >= SETTLED_AFTER_S
        out = {
            "law": self.law.registry_name,
            "periods": int(len(t)),
            "duration_s": float(t[-1] + self.T) if len(t) else 0.0,
            "rms_error_m": float(np.sqrt(np.mean(e ** 2))) if len(e) else None,
            "max_error_m": float(np.abs(e).max()) if len(e) else None,
            "rms_error_after_5s_m": float(np.sqrt(np.mean(e[late] ** 2))) if late.any() else None,
            "max_error_after_5s_m": float(np.abs(e[late]).max()) if late.any() else None,
            "peak_voltage_v": float(np.abs(res["v"]).max()) if len(t) else None,
            "peak_coil_current_a": float(np.abs(res["i_c"]).max()) if len(t) else None,
            "final_gap_m": float(res["z"][-1]) if len(t) else None,
            "law_saturation_periods": dict(self.law.counts),
            "clamp_counts": self.clamp_counts.tolist(),
            "gap_out_of_range_samples": int(self.gap_out_of_range),
        }
        out.update(self.link_summary())
        return out


def summary_line(s: dict) -> str:
    mm = 1e3

    def f(x, scale=mm, fmt=".4f"):
        return "n/a" if x is None else format(x * scale, fmt)
    sat = s.get("law_saturation_periods", {})
    return (f"{s['law']}: gap error RMS {f(s['rms_error_m'])} mm, max {f(s['max_error_m'])} mm; after 5 s "
            f"RMS {f(s['rms_error_after_5s_m'])} mm, max {f(s['max_error_after_5s_m'])} mm; peak |v| "
            f"{f(s['peak_voltage_v'], 1, '.2f')} V, peak |i_c| {f(s['peak_coil_current_a'], 1, '.2f')} A; "
            f"|i_c| limit hit {sat.get('ic_saturated', 0)} periods, u_d clipped "
            f"{sat.get('ud_clipped_low', 0) + sat.get('ud_clipped_high', 0)}, voltage clamps {s['clamp_counts'][0]}")


def _save(plt, fig, path: Path) -> Path:
    """Grid on every axis, tight layout, PNG at 110 dpi, figure closed."""
    for a in fig.axes:
        a.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_maglev(out: Path, res: dict, title: str, truth: dict | None = None,
                model: MaglevModel | None = None) -> list[Path]:
    """gap.png (z_d, z, e and u_d: Figs. 6.2/6.4), coil.png (v, i_c: Figs. 6.3/6.5) and, with
    the rig's truth, parameters.png (L(z(t)), B(z(t), i(t)) against the constant L^, B^: Fig. 6.6)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = res["t"]
    paths = []
    fig, ax = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    ax[0].plot(t, res["z_d"] * 1e3, lw=0.9, label="z_d")
    ax[0].plot(t, res["z"] * 1e3, lw=0.8, label="z (measured)")
    ax[0].set_ylabel("gap z [mm]")
    ax[1].plot(t, res["e"] * 1e3, lw=0.8)
    ax[1].set_ylabel("e = z_d - z [mm]")
    ax[2].plot(t, res["u_d"], lw=0.8)
    ax[2].set_ylabel("u_d [A^2]")
    ax[2].set_xlabel("t [s]")
    ax[0].set_title(f"{title}: gap, error, auxiliary input u_d", fontsize=10)
    ax[0].legend(fontsize=8)
    paths.append(_save(plt, fig, out / "gap.png"))

    fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    ax[0].plot(t, res["v"], lw=0.8)
    ax[0].set_ylabel("coil voltage v [V]")
    ax[1].plot(t, res["i_c"], lw=0.8)
    ax[1].set_ylabel("coil current i_c [A]")
    ax[1].set_xlabel("t [s]")
    ax[0].set_title(f"{title}: coil voltage and current", fontsize=10)
    paths.append(_save(plt, fig, out / "coil.png"))

    if truth is not None and len(truth.get("t", [])):
        fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        ax[0].plot(truth["t"], truth["L"] * 1e3, lw=0.8, label="L(z(t)) plant")
        ax[1].plot(truth["t"], truth["B"], lw=0.8, label="B(z(t), i(t)) plant")
        if model is not None:
            ax[0].axhline(model.inductance_h * 1e3, color="k", ls="--", lw=0.8, label="L^ controller")
            ax[1].axhline(model.backemf_v_s_per_m, color="k", ls="--", lw=0.8, label="B^ controller")
        ax[0].set_ylabel("L [mH]")
        ax[1].set_ylabel("B [V s/m]")
        ax[1].set_xlabel("t [s]")
        ax[0].set_title(f"{title}: time-varying L, B and the constant estimates", fontsize=10)
        for a in ax:
            a.legend(fontsize=8)
        paths.append(_save(plt, fig, out / "parameters.png"))
    return paths


@dataclass(frozen=True)
class MaglevLimits(Limits):
    """limits: of the maglev: the shared ones, `gap_range_m` ([lo, hi] of the gap z in m) and
    the largest plausible gap speed (a larger gap-code step is "implausible")."""

    max_gap_speed_m_s: float = 2.0
    RANGE_KEY: ClassVar[str] = "gap_range_m"
    SPEED_KEYS: ClassVar[tuple[str, ...]] = ("max_gap_speed_m_s",)


class MaglevKind(RigKind):
    """`kind: maglev` (Ch.6): model a MaglevModel, hardware a MaglevHardware, trajectory the
    validated trajectory mapping (each law gets its own GapTrajectory: the start gap is set at
    reset)."""

    name = "maglev"
    law_label = "maglev law"
    dbc_names = ("maglev", "maglev_fd")
    capabilities = frozenset({"sweep"})
    plot_needs_truth = True            # the parameter plot (Fig. 6.6) needs the rig's L(z(t)), B(z(t), i(t))
    default_metric = "rms_error_mm"
    box_metrics = ("rms_error_mm", "max_error_mm", "peak_voltage_v")

    def load(self, path, d, rig_dict, cdict, ctrl_path, rig_path, run, bus):
        from psfb_hil.hil.config import Experiment, limits_of
        where = str(path)
        no_extra_keys(cdict, {"description", "model", "hardware", "laws", "limits"}, str(ctrl_path))
        model = MaglevModel.from_dict(require(cdict, "model", str(ctrl_path), dict), f"{ctrl_path}.model")
        hardware = MaglevHardware.from_dict(cdict.get("hardware", {}) or {}, f"{ctrl_path}.hardware")
        laws = require(cdict, "laws", str(ctrl_path), dict)
        law = self.check_law(require(d, "controller", where, str), f"{where}.controller")
        traj = require(d, "trajectory", where, dict)
        GapTrajectory.from_dict(traj, f"{where}.trajectory")          # validated now, built per law
        return Experiment(path=path, kind=self, name=str(d.get("name", path.stem)), rig_path=rig_path,
                          rig_dict=rig_dict, controller_path=ctrl_path, law=law, laws=laws, model=model,
                          hardware=hardware, trajectory=copy.deepcopy(traj), run=run, bus=dict(bus), raw=d,
                          limits=limits_of(cdict, 1, ctrl_path, MaglevLimits))

    def rig_params(self, exp):
        from psfb_hil.virtual_rig.maglev_plant import MaglevRigParams
        return MaglevRigParams.from_dict(exp.rig_dict, where=str(exp.rig_path))

    def make_rig_core(self, exp):
        from psfb_hil.virtual_rig.maglev_rig import MaglevRigCore
        return MaglevRigCore(self.rig_params(exp), exp.run.period_s, delay_periods=exp.run.command_delay_periods,
                             watchdog_s=exp.run.watchdog_s, lockstep=exp.run.pacing == "lockstep",
                             dbc=exp.dbc_name)

    def controller_codec(self, exp, channel=None):
        hw = exp.hardware
        return MaglevCodec(hw.gap, hw.current, hw.amplifier, exp.model.l_pm_m, channel=channel, dbc=exp.dbc_name)

    def make_law(self, exp, law):
        from psfb_hil.controllers.base import make_law
        traj = GapTrajectory.from_dict(exp.trajectory, f"{exp.path}.trajectory")
        return make_law(law, self.name, exp.model, exp.gains(law), traj, exp.run.period_s,
                        where=f"{exp.controller_path}: laws.{law}", base_dir=exp.controller_path.parent)

    def make_controller_core(self, exp, law=None):
        codec = self.controller_codec(exp)
        return MaglevControllerCore(exp.make_law(law), codec, exp.run.period_s, exp.supervisor(codec),
                                    self.step_limits(exp, codec))

    def step_limits(self, exp, codec):
        return {codec._where["Gap"]: (math.ceil(exp.limits.max_gap_speed_m_s * exp.run.period_s
                                                / codec.gap.lsb_m) + 1, None)}

    def summary_line(self, s):
        return summary_line(s)

    def plot(self, exp, out, res, title, truth=None):
        return plot_maglev(out, res, title, truth, exp.model)

    def describe(self, exp):
        return "gap + coil-current sensors, coil-voltage command"

    def sweep_metrics(self, base):
        return ["rms_error_mm", "max_error_mm", "peak_voltage_v", "peak_coil_current_a", "final_gap_mm",
                "final_state", "ud_clipped", "ic_limited", "clamps"]

    def case_metrics(self, res, settle_s, rig, ctrl):
        from psfb_hil.hil.sweep_run import finite_or_none as _f
        truth = rig.truth()
        t, e = res["t"], res["e"] * 1e3
        el = e[t >= settle_s]
        out = {"rms_error_mm": _f(np.sqrt(np.mean(el ** 2))) if el.size else None,
               "max_error_mm": _f(np.abs(el).max()) if el.size else None,
               "peak_voltage_v": _f(np.abs(res["v"]).max()) if res["v"].size else None,
               "peak_coil_current_a": _f(np.abs(res["i_c"]).max()) if res["i_c"].size else None}
        finite = bool(np.isfinite(e).all() and all(np.isfinite(np.asarray(v, dtype=float)).all()
                                                    for k, v in truth.items() if k != "t"))
        sat = ctrl.law.counts
        out["ud_clipped"] = int(sat["ud_clipped_low"] + sat["ud_clipped_high"])
        out["ic_limited"] = int(sat["ic_saturated"])
        out["final_gap_mm"] = _f(rig.plant.x[0] * 1e3)      # the body's true gap, not the sensor's
        out["final_state"] = ("at magnet" if rig.plant.at_magnet() else
                              "on stop" if rig.plant.on_stop() else "levitating")
        return out, finite

    def monitor_view(self, exp, codec):
        return MaglevMonitorView(exp, codec)


class MaglevMonitorView(MonitorView):
    """The gap z, its reference z_d and error [mm], the coil current [A] and voltage [V]."""

    cols = {"t": "s", "z": "mm", "z_d": "mm", "e": "mm", "i_c": "A", "v": "V"}
    rig_status_extra = ("at_magnet", "on_stop")

    def __init__(self, exp, codec):
        self.codec = codec
        self.traj = GapTrajectory.from_dict(exp.trajectory, "trajectory")
        self.z0 = None

    def phys(self, message, sig, raw):
        c = self.codec
        if sig == "Gap":
            return c.gap.to_metres(raw) + c.l_pm
        if sig == "Current":
            return c.current.to_amps(raw)
        if sig == "Voltage":
            return c.amp.voltage(raw)[0]
        return float(raw)

    def row(self, t, current, commands):
        nan = float("nan")
        z = current.get("Gap", nan)
        if self.z0 is None and math.isfinite(z):
            self.z0 = z
            self.traj.start_at(z)
        zd = self.traj.eval(t)[0]
        return (t, z * 1e3, zd * 1e3, (zd - z) * 1e3, current.get("Current", nan), commands.get("Voltage", nan))

    def figures(self, src, fig, lines, exp):
        from bokeh.models import Span

        from psfb_hil.hil.monitor_page import RED
        f1 = fig("gap z and desired z_d", "mm")
        lines(f1, src, ["z", "z_d"], ["z", "z_d"], ["solid", "dashed"])
        f2 = fig("gap error e = z_d − z", "mm")
        lines(f2, src, ["e"], ["e"])
        f3 = fig("coil current i_c", "A")
        lines(f3, src, ["i_c"], ["i_c"])
        f4 = fig("commanded coil voltage", "V")
        lines(f4, src, ["v"], ["v"])
        for y in (exp.hardware.amplifier.supply_v, -exp.hardware.amplifier.supply_v):
            f4.add_layout(Span(location=y, dimension="width", line_color=RED, line_dash="dotted"))
        return [f1, f2, f3, f4]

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

from psfb_hil.controllers.maglev import (TERMS, MaglevMeasurement, MaglevModel)
from psfb_hil.drivers.maglev import (S_CODES, CurrentSensor, GapSensor, MaglevCodec, MaglevSensorAssembler,
                                     VoltageAmplifier, amp_voltage_k, pack_side_k, voltage_code_k)
from psfb_hil.hil.control_core import ControllerCoreBase
from psfb_hil.hil.results import MaglevSummary
from psfb_hil.hil.rigs import MonitorView, RigKind
from psfb_hil.hil.supervisor import Limits, sup_measure
from psfb_hil.models.jit import kernel, register_warmup, vec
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


# maglev_set_k's period values (MaglevControllerCore._got): z [m], i_c [A], gap range flag, saturated
G_Z, G_IC, G_RANGE, G_SAT = range(4)
# the law's terms the record keeps (REC z_d, e, e_f, u_d, eta_u), as indices into its output row
_LAW_TERMS = np.array([TERMS.index(k) for k in ("z_d", "e", "e_f", "u_d", "eta_u")], dtype=np.int64)


@kernel
def maglev_set_k(vals, cols, hp, got, measure, k, slack, lp):
    """A complete maglev sensor set (the classifier's last accepted raw values `vals`): z =
    gap code * LSB + l_pm (6.2), i_c = current code * LSB, the gap range and saturated flags
    into got (G_*); then, if `measure`, the supervisor's limits on z (sup_measure: its code,
    0 = fine). cols: the gap message, gap, range, the current message, current, saturated
    columns; hp = [gap LSB, l_pm, current LSB]."""
    got[G_Z] = vals[cols[0], cols[1]] * hp[0] + hp[1]
    got[G_IC] = vals[cols[3], cols[4]] * hp[2]
    got[G_RANGE] = vals[cols[0], cols[2]]
    got[G_SAT] = vals[cols[3], cols[5]]
    if measure:
        return sup_measure(k, got[0:0], got[G_Z:G_Z + 1], True, slack, lp)
    return 0


@kernel
def maglev_answer_k(t, v, terms, idx, check, got, rec, r, apar, ib, it, counter, out, clamp_counts):
    """The period's answer: 1 (nothing done, nothing recorded) if `check` and v is not
    finite; else the set-point code (VoltageAmplifier.code, the clamp counted), the command
    frame packed into out (pack_side_k: ib, it is the codec's command Pack, drivers/maglev.py S_*),
    and results row r = [t, z, z_d, e, e_f, i_c, u_d, eta_u, the voltage the amplifier will
    output, v], the five terms terms[idx]. apar: VoltageAmplifier.kernel_par.
    Returns 0, or 2 after a pack error (the caller packs by the Python codec)."""
    if check and not np.isfinite(v):
        return 1
    code, cl = voltage_code_k(v, apar[0], apar[2])
    vec(ib, it, S_CODES)[0] = code
    clamp_counts[0] += cl
    err = pack_side_k(ib, it, counter, out)
    vout, _ = amp_voltage_k(code, apar[0], apar[1])
    row = rec[r]
    row[0], row[1], row[2], row[3], row[4] = t, got[G_Z], terms[idx[0]], terms[idx[1]], terms[idx[2]]
    row[5], row[6], row[7], row[8], row[9] = got[G_IC], terms[idx[3]], terms[idx[4]], vout, v
    return 2 if err != 0 else 0


class MaglevControllerCore(ControllerCoreBase):
    """The maglev's period: maglev_set_k (values and limits), the law's step on the core's one
    measurement, maglev_answer_k (code, command frame, results row); no per-period object
    but python-can's Message (issue 16)."""

    REC = ("t", "z", "z_d", "e", "e_f", "i_c", "u_d", "eta_u", "v", "v_requested")

    def __init__(self, law, codec: MaglevCodec, period_s: float, supervisor=None, step_limits=None):
        super().__init__(law, codec, MaglevSensorAssembler(codec), period_s, supervisor, step_limits)
        self.clamp_counts = np.zeros(1, dtype=np.int64)
        self.gap_out_of_range = 0
        self._rec = np.zeros((0, len(self.REC)))          # one row per answered set, columns REC
        self._got = np.zeros(4)                             # G_*: maglev_set_k's values of the period
        self._cols = np.array(self.assembler._cols, dtype=np.int64)
        self._hp = np.array([codec.gap.lsb_m, codec.l_pm, codec.current.lsb_a])
        self._meas = MaglevMeasurement(t=0.0, z=0.0, i_c=0.0)    # the one measurement the law is given
        self._mcode = 0
        self.sup.slack_timers(0)
        self._zero_terms = np.zeros(5)
        self._zero_idx = np.arange(5, dtype=np.int64)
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
        sup = self.sup
        self._mcode = maglev_set_k(self.assembler.vals, self._cols, self._hp, self._got, measure, k, sup._slack,
                                   sup._lp)

    def _period(self, counter: int, now: float):
        z, i_c, gap_range, i_sat = self._got.tolist()
        t = self.k * self.T
        sup = self.sup
        if gap_range != 0:
            self.gap_out_of_range += 1
            sup.trip("position_range", f"gap sensor out of its range ({'below' if gap_range == 1 else 'above'})",
                     now, self.k)
        if self._mcode:
            sup.measurement_result(self._mcode, self.k, now, (), self._got[G_Z:G_Z + 1], "gap z [m]")
        if sup.faulted:
            return None
        meas = self._meas
        meas.t, meas.z, meas.i_c, meas.gap_range, meas.i_saturated = t, z, i_c, int(gap_range), i_sat != 0.0
        if self.k == 0:
            self.law.reset(meas)
        cmd = self.law.step(t, meas)
        return self._answer(counter, t, float(cmd.v), cmd.out, _LAW_TERMS, True, now)

    def _zero(self, counter: int) -> list:
        t = self.k * self.T
        zd = self.law.traj.eval(t)[0]
        zt = self._zero_terms
        zt[0], zt[1], zt[2:] = zd, zd - self._got[G_Z], float("nan")
        return self._answer(counter, t, 0.0, zt, self._zero_idx, False, 0.0)

    def _answer(self, counter: int, t: float, volts: float, terms: np.ndarray, idx: np.ndarray, check: bool,
                now: float):
        """Code, command frame and results row (maglev_answer_k); None if the law's voltage was
        not finite (the supervisor tripped)."""
        r, c = self._row, self.codec
        res = maglev_answer_k(t, volts, terms, idx, check, self._got, self._rec, r, c.amp_par, c._cb, c._ctab,
                              counter, c.command_out, self.clamp_counts)
        if res == 1:
            self.sup.output_failed([volts], now, self.k)
            return None
        self._row = r + 1
        if res == 0:
            return c.command_frames()
        return [c.frames.message_raw(c._cmd, c._cmd_raw, counter, c.channel)]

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


def _warm_up() -> None:
    """The core's period kernels on the maglev DBC's layout."""
    codec = MaglevCodec(GapSensor(), CurrentSensor(), VoltageAmplifier(), 0.003)
    fs = codec.frames
    vals = np.zeros((len(fs.by_index), fs.cdb.maxsig), dtype=np.int64)
    got, lp = np.zeros(4), np.zeros(16)
    maglev_set_k(vals, np.zeros(6, dtype=np.int64), np.ones(3), got, True, 0, np.zeros(1, dtype=np.int64), lp)
    maglev_answer_k(0.0, 1.0, np.zeros(15), _LAW_TERMS, True, got, np.zeros((1, 10)), 0, codec.amp_par, codec._cb,
                    codec._ctab, 1, codec.command_out, np.zeros(1, dtype=np.int64))


register_warmup("maglev controller core", _warm_up)

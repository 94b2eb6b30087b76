"""The maglev rig (Ch.6) in the hil layer: experiment loading (`kind: maglev`), the controller
core (gap + coil-current frames in, coil-voltage frame out), results, plots (Figs. 6.2-6.6).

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
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.maglev import (MAGLEV_REGISTRY, MaglevMeasurement, MaglevModel)
from drivers.maglev import CurrentSensor, GapSensor, MaglevCodec, MaglevSensorAssembler, VoltageAmplifier
from hil.control_core import ControllerCoreBase
from models.maglev import GapTrajectory
from models.validate import ConfigError, as_float, no_extra_keys, require

SETTLED_AFTER_S = 5.0          # the issue's "after 5 s" figures


@dataclass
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
        self._cap = 0
        self._rec = np.zeros((0, len(self.REC)))          # one row per answered set, columns REC
        self._pos = np.zeros(1)
        self._got = (0.0, 0.0, 0, False)
        self._grow()

    @property
    def rec(self) -> dict[str, np.ndarray]:
        """The results arrays by name (column views, recorded rows and the free ones)."""
        return {k: self._rec[:, j] for j, k in enumerate(self.REC)}

    def _grow(self) -> None:
        if self._row < self._cap:
            return
        cap = max(1024, 2 * self._cap)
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

    def summary(self) -> dict:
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


def load_maglev_experiment(path: Path, d: dict, rig_dict: dict, cdict: dict, ctrl_path: Path,
                           rig_path: Path, run, bus: dict):
    """The maglev side of hil.config.load_experiment (the files are read and merged there)."""
    from hil.config import MaglevExperiment, _limits
    where = str(path)
    no_extra_keys(cdict, {"description", "model", "hardware", "laws", "limits"}, str(ctrl_path))
    model = MaglevModel.from_dict(require(cdict, "model", str(ctrl_path), dict), f"{ctrl_path}.model")
    hardware = MaglevHardware.from_dict(cdict.get("hardware", {}) or {}, f"{ctrl_path}.hardware")
    laws = require(cdict, "laws", str(ctrl_path), dict)
    law = require(d, "controller", where, str)
    if law not in MAGLEV_REGISTRY:
        raise ConfigError(f"{where}.controller: unknown maglev law {law!r} (known: {sorted(MAGLEV_REGISTRY)})")
    traj = require(d, "trajectory", where, dict)
    GapTrajectory.from_dict(traj, f"{where}.trajectory")          # validated now, built per law
    return MaglevExperiment(path=path, name=str(d.get("name", path.stem)), rig_path=rig_path, rig_dict=rig_dict,
                            controller_path=ctrl_path, law=law, laws=laws, model=model, hardware=hardware,
                            trajectory=copy.deepcopy(traj), run=run, bus=dict(bus), raw=d,
                            limits=_limits(cdict, 1, ctrl_path))

"""The tendon-driven rigs (Ch.2-5): n links, m tendons/motors (1-link/2-tendon, the 2-link/
4-motor rig of the experiments, 2-link/6-tendon), behind one `RigKind`."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from psfb_hil.drivers.channels import Amplifier, Encoder, LoadCell
from psfb_hil.hil.rigs import MonitorView, RigKind
from psfb_hil.hil.supervisor import Limits
from psfb_hil.models.validate import ConfigError, as_float, as_vector, no_extra_keys, require


@dataclass(frozen=True)
class Hardware:
    """The controller's view of the sensors and amplifiers (calibration of the installation)."""

    encoder: Encoder
    cells: list[LoadCell]
    amplifier: Amplifier

    @classmethod
    def from_dict(cls, d: dict, m: int, where="hardware") -> "Hardware":
        no_extra_keys(d, {"encoder_cpr", "load_cell", "torque_constant_nm_per_a", "current_limit_a",
                          "source"}, where)
        cpr = int(as_float(d.get("encoder_cpr", 20000), f"{where}.encoder_cpr", positive=True))
        cell = d.get("load_cell", {}) or {}
        no_extra_keys(cell, {"gain_n_per_code", "zero_code", "source"}, f"{where}.load_cell")
        gains = as_vector(cell.get("gain_n_per_code", 0.006), f"{where}.load_cell.gain_n_per_code", m,
                          positive=True)
        zeros = as_vector(cell.get("zero_code", 400), f"{where}.load_cell.zero_code", m, nonneg=True)
        kt = as_float(d.get("torque_constant_nm_per_a", 0.0302), f"{where}.torque_constant_nm_per_a",
                      positive=True)
        imax = as_float(d.get("current_limit_a", 11.0), f"{where}.current_limit_a", positive=True)
        return cls(Encoder(cpr=cpr), [LoadCell(g, z) for g, z in zip(gains, zeros)],
                   Amplifier(kt_nm_per_a=kt, i_max_a=imax))


@dataclass(frozen=True)
class TendonLimits(Limits):
    """limits: of a tendon rig: the shared ones, `link_range_rad` (per link [lo, hi] rad) and
    the largest plausible link and motor speeds (a larger encoder step is "implausible")."""

    max_link_speed_rad_s: float = 100.0
    max_motor_speed_rad_s: float = 1000.0
    RANGE_KEY: ClassVar[str] = "link_range_rad"
    SPEED_KEYS: ClassVar[tuple[str, ...]] = ("max_link_speed_rad_s", "max_motor_speed_rad_s")


class TendonKind(RigKind):
    name = "tendon"
    law_label = "law"
    dbc_names = ("tendon_rig", "tendon_rig_fd")
    capabilities = frozenset({"continuous", "analyze", "replay", "calibrate", "sweep", "faults"})
    default_metric = "rms_error_deg_max"
    box_metrics = ("rms_error_deg_max", "max_error_deg_max", "min_tension_n", "peak_torque_nm")

    # ---------------------------------------------------------------- loading
    def load(self, path, d, rig_dict, cdict, ctrl_path, rig_path, run, bus):
        from psfb_hil.controllers.base import ControllerModel
        from psfb_hil.hil.config import Experiment, limits_of, load_curve_file
        from psfb_hil.models.trajectory import trajectory_from_dict
        where = str(path)
        tend = rig_dict.get("tendons")
        if isinstance(tend, dict) and isinstance(tend.get("tendon_curve"), str):
            # a calibrated curve replaces the rig's s2, s3 (the rig's other tendon keys stay)
            tend.update({k: v for k, v in load_curve_file(tend.pop("tendon_curve"),
                                                          f"{where}: rig tendons.tendon_curve").items()
                         if k != "source"})
        cmodel = cdict.get("model")
        if isinstance(cmodel, dict) and isinstance(cmodel.get("tendon_curve"), str):
            cmodel["tendon_curve"] = load_curve_file(cmodel["tendon_curve"], f"{where}: controller model.tendon_curve")
        no_extra_keys(cdict, {"description", "model", "hardware", "laws", "limits"}, str(ctrl_path))
        model = ControllerModel.from_dict(require(cdict, "model", str(ctrl_path), dict), f"{ctrl_path}.model")
        hardware = Hardware.from_dict(cdict.get("hardware", {}) or {}, model.m, f"{ctrl_path}.hardware")
        laws = require(cdict, "laws", str(ctrl_path), dict)
        law = self.check_law(require(d, "controller", where, str), f"{where}.controller")
        traj = trajectory_from_dict(require(d, "trajectory", where, dict), model.n, f"{where}.trajectory")
        return Experiment(path=path, kind=self, name=str(d.get("name", path.stem)), rig_path=rig_path,
                          rig_dict=rig_dict, controller_path=ctrl_path, law=law, laws=laws, model=model,
                          hardware=hardware, trajectory=traj, run=run, bus=dict(bus), raw=d,
                          limits=limits_of(cdict, model.n, ctrl_path, TendonLimits))

    # ---------------------------------------------------------------- rig side
    def rig_params(self, exp):
        from psfb_hil.virtual_rig.tendon_plant import TendonRigParams
        p = TendonRigParams.from_dict(exp.rig_dict, where=str(exp.rig_path))
        if (p.n, p.m) != (exp.model.n, exp.model.m):
            raise ConfigError(f"{exp.rig_path}: rig has n={p.n}, m={p.m} but controller file "
                              f"{exp.controller_path} describes n={exp.model.n}, m={exp.model.m}")
        return p

    def make_rig_core(self, exp):
        from psfb_hil.virtual_rig.tendon_rig import TendonRigCore
        return TendonRigCore(self.rig_params(exp), exp.run.period_s, delay_periods=exp.run.command_delay_periods,
                             watchdog_s=exp.run.watchdog_s, lockstep=exp.run.pacing == "lockstep",
                             dbc=exp.dbc_name)

    # ---------------------------------------------------------------- controller side
    def controller_codec(self, exp, channel=None):
        """The layout of this rig, the controller's own view of the sensors and amplifiers
        (the hardware section)."""
        from psfb_hil.drivers.tendon_rig import TendonRigCodec
        hw = exp.hardware
        return TendonRigCodec(exp.model.n, exp.model.m, hw.encoder, hw.cells, hw.amplifier, channel=channel,
                              dbc=exp.dbc_name)

    def make_law(self, exp, law):
        from psfb_hil.controllers.base import make_law
        return make_law(law, self.name, exp.model, exp.gains(law), exp.trajectory, exp.run.period_s,
                        where=f"{exp.controller_path}: laws.{law}", base_dir=exp.controller_path.parent)

    def make_controller_core(self, exp, law=None):
        from psfb_hil.hil.control_core import TendonControllerCore
        codec = self.controller_codec(exp)
        return TendonControllerCore(exp.make_law(law), codec, exp.run.period_s, exp.supervisor(codec),
                                    self.step_limits(exp, codec))

    def step_limits(self, exp, codec):
        per_rad = codec.encoder.cpr / (2 * math.pi) * exp.run.period_s
        lim = {}
        for (msg, sig) in codec.layout.links:
            lim[(msg, sig)] = (math.ceil(exp.limits.max_link_speed_rad_s * per_rad) + 1, codec.encoder.wire_bits)
        for (msg, sig) in codec.layout.motors:
            lim[(msg, sig)] = (math.ceil(exp.limits.max_motor_speed_rad_s * per_rad) + 1, codec.encoder.wire_bits)
        return lim

    # ---------------------------------------------------------------- results
    def summary_line(self, s):
        rms = ", ".join(f"{x:.3f}" for x in s["rms_error_deg"])
        mx = ", ".join(f"{x:.3f}" for x in s["max_error_deg"])
        return (f"{s['law']}: RMS error [{rms}] deg, max [{mx}] deg, min tension "
                f"{min(s['min_tension_n']) if s['min_tension_n'] else float('nan'):.2f} N, "
                f"clamps {s['clamp_counts']}")

    def plot(self, exp, out, res, title, truth=None):
        """The run's PNGs (errors, torques, tensions); the rig's truth is not needed."""
        from psfb_hil.hil.results import plot_results
        return plot_results(out, res, title)

    def describe(self, exp):
        return f"n = {exp.model.n} links, m = {exp.model.m} motors"

    # ---------------------------------------------------------------- sweep
    def sweep_metrics(self, base):
        n_links = len(base.get("trajectory", {}).get("links", [])) or 1
        m = [f"{w}_error_deg_{s}{i + 1}" for s in ("", "run_") for w in ("rms", "max") for i in range(n_links)]
        return m + ["rms_error_deg_max", "max_error_deg_max", "min_tension_n", "max_tension_n", "peak_torque_nm",
                    "clamps"]

    def case_metrics(self, res, settle_s, rig, ctrl):
        from psfb_hil.hil.sweep_run import finite_or_none as _f
        truth = rig.truth()
        t, e = res["t"], np.degrees(res["e"])
        n = e.shape[1] if e.ndim == 2 else 1
        late = t >= settle_s
        out = {}
        for i in range(n):
            ei = e[late, i] if late.any() else np.zeros(0)
            out[f"rms_error_deg_{i + 1}"] = _f(np.sqrt(np.mean(ei ** 2))) if ei.size else None
            out[f"max_error_deg_{i + 1}"] = _f(np.abs(ei).max()) if ei.size else None
        for i in range(n):
            ei = e[:, i]
            out[f"rms_error_deg_run_{i + 1}"] = _f(np.sqrt(np.mean(ei ** 2))) if ei.size else None
            out[f"max_error_deg_run_{i + 1}"] = _f(np.abs(ei).max()) if ei.size else None
        rms = [out[f"rms_error_deg_{i + 1}"] for i in range(n)]
        mx = [out[f"max_error_deg_{i + 1}"] for i in range(n)]
        out["rms_error_deg_max"] = None if None in rms else max(rms)
        out["max_error_deg_max"] = None if None in mx else max(mx)
        ten, tau = res["tension"], res["tau"]
        out["min_tension_n"] = _f(np.nanmin(ten)) if ten.size and np.isfinite(ten).any() else None
        out["max_tension_n"] = _f(np.nanmax(ten)) if ten.size and np.isfinite(ten).any() else None
        out["peak_torque_nm"] = _f(np.nanmax(np.abs(tau))) if tau.size and np.isfinite(tau).any() else None
        finite = bool(np.isfinite(e).all() and all(np.isfinite(v).all() for k, v in truth.items()
                                                    if k in ("q", "qd", "theta", "theta_d")))
        return out, finite

    # ---------------------------------------------------------------- monitor
    def monitor_view(self, exp, codec):
        return TendonMonitorView(exp, codec)


class TendonMonitorView(MonitorView):
    """Link angles, desired angles and errors [deg]; tensions [N], commanded currents [A]
    and motor angles [deg] per tendon."""

    def __init__(self, exp, codec):
        from psfb_hil.drivers.channels import EncoderUnwrapper
        self.codec, self.lay, self.traj = codec, codec.layout, exp.trajectory
        n, m = exp.model.n, exp.model.m
        self.cols = {"t": "s"}
        for i in range(n):
            self.cols.update({f"q{i + 1}": "deg", f"qd{i + 1}": "deg", f"e{i + 1}": "deg"})
        for j in range(m):
            self.cols.update({f"f{j + 1}": "N", f"i{j + 1}": "A", f"th{j + 1}": "deg"})
        self.unwrap = {sig: EncoderUnwrapper(codec.encoder.wire_bits)
                       for _, sig in list(self.lay.links) + list(self.lay.motors)}

    def phys(self, message, sig, raw):
        c = self.codec
        if sig in self.unwrap:
            return c.encoder.to_rad(self.unwrap[sig].update(raw))
        if sig.startswith("Tension_"):
            return c.cells[int(sig.split("_")[1]) - 1].to_newton(raw)[0]
        if sig.startswith("Current_"):
            return c.amp.current(raw)[0]
        return float(raw)

    def row(self, t, current, commands):
        lay, nan = self.lay, float("nan")
        qd = self.traj.eval(t, 0)[0]
        row = [t]
        for i, (_, sig) in enumerate(lay.links):
            q = current.get(sig, nan)
            row += [math.degrees(q), math.degrees(qd[i]), math.degrees(qd[i] - q)]
        for j in range(lay.m):
            row += [current.get(lay.cells[j][1], nan), commands.get(lay.commands[j][1], nan),
                    math.degrees(current.get(lay.motors[j][1], nan))]
        return tuple(row)

    def figures(self, src, fig, lines, exp):
        from bokeh.models import Range1d, Span
        from psfb_hil.hil.monitor_page import RED as red
        n, m = exp.model.n, exp.model.m
        f1 = fig("link angles q and desired q_d", "deg")
        lines(f1, src, [c for i in range(n) for c in (f"q{i + 1}", f"qd{i + 1}")],
              [c for i in range(n) for c in (f"q{i + 1}", f"q_d{i + 1}")],
              [d for _ in range(n) for d in ("solid", "dashed")])
        f2 = fig("tracking error e = q_d − q", "deg")
        lines(f2, src, [f"e{i + 1}" for i in range(n)], [f"e{i + 1}" for i in range(n)])
        f3 = fig("tendon tensions (load cells) with the supervisor's limits", "N")
        lines(f3, src, [f"f{j + 1}" for j in range(m)], [f"f{j + 1}" for j in range(m)])
        for y in (exp.limits.tension_slack_n, exp.limits.tension_max_n):
            f3.add_layout(Span(location=y, dimension="width", line_color=red, line_dash="dotted"))
        f4 = fig("commanded currents with the amplifier clamp", "A")
        lines(f4, src, [f"i{j + 1}" for j in range(m)], [f"i{j + 1}" for j in range(m)])
        imax = exp.hardware.amplifier.i_max_a
        for y in (imax, -imax):
            f4.add_layout(Span(location=y, dimension="width", line_color=red, line_dash="dotted"))
        f4.y_range = Range1d(-1.1 * imax, 1.1 * imax)
        f5 = fig("motor angles", "deg")
        lines(f5, src, [f"th{j + 1}" for j in range(m)], [f"th{j + 1}" for j in range(m)])
        return [f1, f2, f3, f4, f5]

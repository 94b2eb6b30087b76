"""Experiment configuration: one YAML naming a rig file, a controller file, a bus and a run.

    name: tendon-2link-4motor
    rig: rigs/tendon-2link-4motor.yaml            # true plant (virtual rig only)
    controller_file: controllers/tendon-2link-4motor.yaml   # law estimates + gains
    controller: pid                               # registry name
    trajectory: {links: [...]}
    run: {duration_s: 20, period_s: 0.001, pacing: lockstep, ...}
    bus: {interface: auto}                        # or socketcan/udp_multicast/virtual/remote/...

    rig_overrides: {...}                          # merged into the rig file (deep)
    controller_overrides: {...}                   # merged into the controller file (deep)

A tendon curve fitted by `hil calibrate` is used by naming its output file: controller
file `model: {tendon_curve: stiffness.yaml}` (what the model-based laws assume), rig file
`tendons: {tendon_curve: stiffness.yaml}` (a virtual rig of the calibrated tendons, in
place of its s2_n_per_m, s3_n_per_m3), or either through the override blocks above.

Relative paths are relative to the file that names them. `--config NAME` also finds
the experiment files shipped in configs/ (works from a wheel too).
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import yaml

from controllers.base import REGISTRY, ControllerModel
from controllers.maglev import MAGLEV_REGISTRY
from drivers.channels import Amplifier, Encoder, LoadCell
from models.trajectory import Trajectory, trajectory_from_dict
from hil.supervisor import Limits, SupervisionSettings, Supervisor
from models.validate import ConfigError, as_float, as_vector, no_extra_keys, require

PACINGS = ("lockstep", "realtime")


def packaged_configs_dir() -> Path:
    return Path(str(resources.files("configs")))


def resolve_config_path(name: str | Path) -> Path:
    p = Path(name)
    if p.is_file():
        return p
    for cand in (packaged_configs_dir() / p, packaged_configs_dir() / f"{p}.yaml"):
        if cand.is_file():
            return cand
    raise ConfigError(f"config {str(name)!r}: no such file (and no packaged config of that name; "
                      f"known: {', '.join(sorted(x.stem for x in packaged_configs_dir().glob('*.yaml')))})")


def load_yaml(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}:{mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}{where}: invalid YAML ({problem})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at top level, got {type(data).__name__}")
    return data


@dataclass
class RealtimeSettings:
    """run.realtime: what drivers/realtime.py asks the kernel for (pacing: realtime only)."""

    mode: str = "tuned"            # tuned | plain
    priority: int = 50             # SCHED_FIFO priority (1..99); 0: leave the scheduler alone
    cpu: int | None = None         # pin to this CPU (None: leave the affinity)
    lock_memory: bool = True
    timer_slack_ns: int = 1000
    spin_s: float = 200e-6         # spin this long before each deadline
    gc_freeze: bool = True
    # PM QoS CPU wake-up latency held for the run (/dev/cpu_dma_latency, as cyclictest does):
    # 0 keeps idle CPUs in their polling state, so a frame or timer wakes a node in us, not in
    # the 0.1-2 ms a halted vCPU takes to come back (measured: docs/safety.md 5b); None: not asked
    cpu_dma_latency_us: int | None = 0

    @classmethod
    def from_dict(cls, d: dict, where: str = "run.realtime") -> "RealtimeSettings":
        no_extra_keys(d, set(cls.__dataclass_fields__), where)
        out = cls()
        if "mode" in d:
            if d["mode"] not in ("tuned", "plain"):
                raise ConfigError(f"{where}.mode: expected tuned or plain, got {d['mode']!r}")
            out.mode = d["mode"]
        if "priority" in d:
            out.priority = int(as_float(d["priority"], f"{where}.priority", nonneg=True))
            if out.priority > 99:
                raise ConfigError(f"{where}.priority: SCHED_FIFO priorities are 1..99, got {out.priority}")
        if d.get("cpu") is not None:
            out.cpu = int(as_float(d["cpu"], f"{where}.cpu", nonneg=True))
        for key in ("lock_memory", "gc_freeze"):
            if key in d:
                if not isinstance(d[key], bool):
                    raise ConfigError(f"{where}.{key}: expected true or false")
                setattr(out, key, d[key])
        if "timer_slack_ns" in d:
            out.timer_slack_ns = int(as_float(d["timer_slack_ns"], f"{where}.timer_slack_ns", positive=True))
        if "cpu_dma_latency_us" in d:
            v = d["cpu_dma_latency_us"]
            out.cpu_dma_latency_us = None if v is None else int(as_float(v, f"{where}.cpu_dma_latency_us", nonneg=True))
        if "spin_s" in d:
            out.spin_s = as_float(d["spin_s"], f"{where}.spin_s", nonneg=True)
            if out.spin_s > 0.01:
                raise ConfigError(f"{where}.spin_s: {out.spin_s} s of spinning per period is not a spin")
        return out


@dataclass
class RunSettings:
    duration_s: float = 20.0
    period_s: float = 0.001
    pacing: str = "lockstep"
    command_delay_periods: int = 1
    watchdog_s: float = 0.05
    lockstep_timeout_s: float = 10.0
    startup_timeout_s: float = 30.0
    sensor_timeout_s: float = 2.0
    # how long a node retries a frame the kernel refuses with ENOBUFS (transmit queue
    # full) before it stops with an error; a healthy 1 Mbit/s bus drains a frame in ~0.13 ms
    tx_queue_full_s: float = 0.1
    # real-time pacing of both nodes (drivers/realtime.py); only used with pacing: realtime
    realtime: RealtimeSettings = field(default_factory=RealtimeSettings)
    # the controller's supervisor (hil/supervisor.py); its message timeouts act in real time only
    supervision: SupervisionSettings = field(default_factory=SupervisionSettings)

    @classmethod
    def from_dict(cls, d: dict, where="run") -> "RunSettings":
        no_extra_keys(d, set(cls.__dataclass_fields__), where)
        out = cls()
        if d.get("realtime") is not None:
            if not isinstance(d["realtime"], dict):
                raise ConfigError(f"{where}.realtime: expected a mapping")
            out.realtime = RealtimeSettings.from_dict(d["realtime"], f"{where}.realtime")
        if d.get("supervision") is not None:
            if not isinstance(d["supervision"], dict):
                raise ConfigError(f"{where}.supervision: expected a mapping")
            out.supervision = SupervisionSettings.from_dict(d["supervision"], f"{where}.supervision")
        for key in ("duration_s", "period_s", "watchdog_s", "lockstep_timeout_s",
                    "startup_timeout_s", "sensor_timeout_s", "tx_queue_full_s"):
            if key in d:
                setattr(out, key, as_float(d[key], f"{where}.{key}", positive=True))
        if "pacing" in d:
            out.pacing = d["pacing"]
        if "command_delay_periods" in d:
            out.command_delay_periods = d["command_delay_periods"]
        out.validate(where)
        return out

    def validate(self, where="run") -> None:
        if self.pacing not in PACINGS:
            raise ConfigError(f"{where}.pacing: expected one of {PACINGS}, got {self.pacing!r}")
        if self.command_delay_periods not in (0, 1):
            raise ConfigError(f"{where}.command_delay_periods: expected 0 or 1, got {self.command_delay_periods!r}")
        if self.pacing == "realtime" and self.command_delay_periods != 1:
            raise ConfigError(f"{where}.command_delay_periods: a real-time rig always has one period "
                              f"of delay; 0 is only possible with pacing lockstep")
        if self.period_s > 0.1:
            raise ConfigError(f"{where}.period_s: {self.period_s} s is not a control period (> 0.1 s)")


@dataclass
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


@dataclass
class Experiment:
    path: Path
    name: str
    rig_path: Path
    rig_dict: dict
    controller_path: Path
    law: str
    laws: dict
    model: ControllerModel
    hardware: Hardware
    trajectory: Trajectory
    run: RunSettings
    bus: dict
    raw: dict = field(repr=False, default_factory=dict)
    limits: Limits = field(default_factory=Limits)
    kind = "tendon"
    registry = REGISTRY
    dbc_names = ("tendon_rig", "tendon_rig_fd")       # classic CAN, CAN FD (bus.fd)

    @property
    def fd(self) -> bool:
        """The config's bus is CAN FD (`bus: {fd: true}`): the rig's FD DBC, FD frames."""
        return bool(self.bus.get("fd", False))

    @property
    def dbc_name(self) -> str:
        return self.dbc_names[1] if self.fd else self.dbc_names[0]

    @property
    def secoc_key_file(self) -> Path | None:
        """bus.secoc.key_file (drivers/secoc.py), relative to the config's folder; None: off."""
        sec = self.bus.get("secoc")
        if not sec:
            return None
        p = Path(sec["key_file"]).expanduser()
        return p if p.is_absolute() else (self.path.parent / p)

    def secoc_offsets(self, codec) -> dict:
        """{frame id: trailer offset} of the frames SecOC protects: commands and enables."""
        from drivers.secoc import protected_offsets
        return protected_offsets(codec.frames, list(codec.layout.command_messages) + ["CTRL_AmpEnable"])

    def supervisor(self, codec) -> Supervisor:
        from hil.control_core import sensor_cycles
        return Supervisor(self.run.supervision, self.limits, self.run.period_s, sensor_cycles(codec, self.run.period_s),
                          timeouts_active=self.run.pacing == "realtime")

    def step_limits(self, codec) -> dict:
        """Largest raw step per period of each encoder signal (FrameClassifier "implausible")."""
        per_rad = codec.encoder.cpr / (2 * math.pi) * self.run.period_s
        lim = {}
        for (msg, sig) in codec.layout.links:
            lim[(msg, sig)] = (math.ceil(self.limits.max_link_speed_rad_s * per_rad) + 1, codec.encoder.wire_bits)
        for (msg, sig) in codec.layout.motors:
            lim[(msg, sig)] = (math.ceil(self.limits.max_motor_speed_rad_s * per_rad) + 1, codec.encoder.wire_bits)
        return lim

    def make_rig_core(self):
        from virtual_rig.tendon_rig import TendonRigCore
        return TendonRigCore(self.rig_params(), self.run.period_s, delay_periods=self.run.command_delay_periods,
                             watchdog_s=self.run.watchdog_s, lockstep=self.run.pacing == "lockstep",
                             dbc=self.dbc_name)

    def make_controller_core(self, law_name: str | None = None):
        from hil.control_core import TendonControllerCore
        codec = self.controller_codec()
        return TendonControllerCore(self.make_law(law_name), codec, self.run.period_s,
                                    self.supervisor(codec), self.step_limits(codec))

    def summary_line(self, s: dict) -> str:
        rms = ", ".join(f"{x:.3f}" for x in s["rms_error_deg"])
        mx = ", ".join(f"{x:.3f}" for x in s["max_error_deg"])
        return (f"{s['law']}: RMS error [{rms}] deg, max [{mx}] deg, min tension "
                f"{min(s['min_tension_n']) if s['min_tension_n'] else float('nan'):.2f} N, "
                f"clamps {s['clamp_counts']}")

    def plot(self, out: Path, res: dict, title: str, truth: dict | None = None) -> list:
        """The run's PNGs (errors, torques, tensions); the rig's truth is not needed."""
        from hil.results import plot_results
        return plot_results(out, res, title)

    def rig_params(self):
        from virtual_rig.tendon_plant import TendonRigParams
        p = TendonRigParams.from_dict(self.rig_dict, where=str(self.rig_path))
        if (p.n, p.m) != (self.model.n, self.model.m):
            raise ConfigError(f"{self.rig_path}: rig has n={p.n}, m={p.m} but controller file "
                              f"{self.controller_path} describes n={self.model.n}, m={self.model.m}")
        return p

    def controller_codec(self, channel: str | None = None):
        """The controller side's frame codec: the layout of this rig, the controller's
        own view of the sensors and amplifiers (the hardware section)."""
        from drivers.tendon_rig import TendonRigCodec
        hw = self.hardware
        return TendonRigCodec(self.model.n, self.model.m, hw.encoder, hw.cells, hw.amplifier, channel=channel,
                              dbc=self.dbc_name)

    def gains(self, law: str | None = None) -> dict:
        law = law or self.law
        if law not in self.laws:
            raise ConfigError(f"{self.controller_path}: no gains for law {law!r} under 'laws' "
                              f"(has: {sorted(self.laws)})")
        gains = self.laws[law] or {}
        over = self.raw.get("gains")
        if over and law == self.law:
            if not isinstance(over, dict):
                raise ConfigError(f"{self.path}.gains: expected a mapping of gain overrides")
            gains = deep_merge(gains, over)
        return gains

    def make_law(self, law: str | None = None):
        from controllers.base import make_controller
        law = law or self.law
        return make_controller(law, self.model, self.gains(law), self.trajectory, self.run.period_s,
                               base_dir=self.controller_path.parent)

    def with_overrides(self, controller=None, duration=None, pacing=None):
        exp = copy.copy(self)
        exp.run = copy.copy(self.run)
        if controller is not None:
            if controller not in self.registry:
                raise ConfigError(f"--controller: unknown law {controller!r} for the {self.kind} rig "
                                  f"(known: {sorted(self.registry)})")
            exp.law = controller
        if duration is not None:
            if duration <= 0:
                raise ConfigError(f"--duration: must be > 0, got {duration}")
            exp.run.duration_s = float(duration)
        if pacing is not None:
            exp.run.pacing = pacing
            if pacing == "realtime":
                exp.run.command_delay_periods = 1
        exp.run.validate("run")
        return exp


class MaglevExperiment(Experiment):
    """`kind: maglev` (hil/maglev.py): model is a MaglevModel, hardware a MaglevHardware,
    trajectory the validated trajectory mapping (each law gets its own GapTrajectory: the
    start gap is set at reset)."""

    kind = "maglev"
    registry = MAGLEV_REGISTRY
    dbc_names = ("maglev", "maglev_fd")

    def rig_params(self):
        from virtual_rig.maglev_plant import MaglevRigParams
        return MaglevRigParams.from_dict(self.rig_dict, where=str(self.rig_path))

    def make_rig_core(self):
        from virtual_rig.maglev_rig import MaglevRigCore
        return MaglevRigCore(self.rig_params(), self.run.period_s, delay_periods=self.run.command_delay_periods,
                             watchdog_s=self.run.watchdog_s, lockstep=self.run.pacing == "lockstep",
                             dbc=self.dbc_name)

    def controller_codec(self, channel: str | None = None):
        from drivers.maglev import MaglevCodec
        hw = self.hardware
        return MaglevCodec(hw.gap, hw.current, hw.amplifier, self.model.l_pm_m, channel=channel, dbc=self.dbc_name)

    def make_law(self, law: str | None = None):
        from controllers.maglev import make_maglev_controller
        from models.maglev import GapTrajectory
        law = law or self.law
        traj = GapTrajectory.from_dict(self.trajectory, f"{self.path}.trajectory")
        return make_maglev_controller(law, self.model, self.gains(law), traj, self.run.period_s,
                                      where=f"{self.controller_path}: laws.{law}")

    def make_controller_core(self, law_name: str | None = None):
        from hil.maglev import MaglevControllerCore
        codec = self.controller_codec()
        return MaglevControllerCore(self.make_law(law_name), codec, self.run.period_s, self.supervisor(codec),
                                    self.step_limits(codec))

    def step_limits(self, codec) -> dict:
        return {codec._where["Gap"]: (math.ceil(self.limits.max_gap_speed_m_s * self.run.period_s
                                                     / codec.gap.lsb_m) + 1, None)}

    def summary_line(self, s: dict) -> str:
        from hil.maglev import summary_line
        return summary_line(s)

    def plot(self, out: Path, res: dict, title: str, truth: dict | None = None) -> list:
        from hil.maglev import plot_maglev
        return plot_maglev(out, res, title, truth, self.model)


def deep_merge(base: dict, over: dict) -> dict:
    """base with over's keys replaced recursively (mappings merged, everything else replaced)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


EXPERIMENT_KEYS = {"name", "description", "kind", "base", "rig", "controller_file", "controller",
                   "trajectory", "run", "bus", "rig_overrides", "controller_overrides", "continuous", "gains"}

# where a `hil calibrate` output can be named instead of s2/s3 values: (section, key) of the
# rig file and of the controller file, and the override blocks of an experiment that reach them
CURVE_REFS = {"rig_overrides": ("tendons", "tendon_curve"), "controller_overrides": ("model", "tendon_curve")}


def _resolve_curve_ref(d: dict, section: str, base: Path) -> None:
    """Make a file reference d[section]['tendon_curve'] absolute (relative to `base`)."""
    sec = d.get(section)
    if isinstance(sec, dict) and isinstance(sec.get("tendon_curve"), str):
        sec["tendon_curve"] = str((base / sec["tendon_curve"]).resolve())


def load_curve_file(path: str, where: str) -> dict:
    """The `tendon_curve` mapping of a `hil calibrate` output (s2_n_per_m, s3_n_per_m3, source)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{where}: no such file {p}")
    tc = load_yaml(p).get("tendon_curve")
    if not isinstance(tc, dict) or "s2_n_per_m" not in tc or "s3_n_per_m3" not in tc:
        raise ConfigError(f"{where}: {p} has no tendon_curve mapping with s2_n_per_m, s3_n_per_m3 "
                          f"(is it a `hil calibrate` output?)")
    return {"s2_n_per_m": tc["s2_n_per_m"], "s3_n_per_m3": tc["s3_n_per_m3"],
            "source": f"{p} ({tc.get('source', 'no source given')})"}


def load_experiment_dict(path: Path, depth: int = 0) -> dict:
    """An experiment mapping; `base: OTHER.yaml` starts from OTHER (its rig and controller
    paths resolved against OTHER's directory) and overrides it key by key (deep merge)."""
    d = load_yaml(path)
    no_extra_keys(d, EXPERIMENT_KEYS, str(path))
    for key in ("rig", "controller_file"):
        if key in d:
            d[key] = str((path.parent / require(d, key, str(path), str)).resolve())
    for key, (section, _) in CURVE_REFS.items():
        if isinstance(d.get(key), dict):
            _resolve_curve_ref(d[key], section, path.parent)
    if "base" not in d:
        return d
    if depth > 4:
        raise ConfigError(f"{path}.base: more than 4 levels of base files")
    base_path = (path.parent / require(d, "base", str(path), str)).resolve()
    if not base_path.is_file():
        raise ConfigError(f"{path}.base: no such file {base_path}")
    over = {k: v for k, v in d.items() if k != "base"}
    base = load_experiment_dict(base_path, depth + 1)
    if "controller" in over and over["controller"] != base.get("controller") and "gains" not in over:
        # a base's `gains:` overrides belong to the base's law; a file that runs another law
        # does not inherit them (they would be unknown keys of that law)
        base.pop("gains", None)
    return deep_merge(base, over)


def _with_overrides(base: dict, exp: dict, key: str, base_path: Path, where: str) -> dict:
    """A rig or controller mapping with the experiment's `key` block merged in; a curve file
    named in the base file itself is made relative to that file first."""
    _resolve_curve_ref(base, CURVE_REFS[key][0], base_path.parent)
    if exp.get(key) is None:
        return base
    if not isinstance(exp[key], dict):
        raise ConfigError(f"{where}.{key}: expected a mapping")
    return deep_merge(base, exp[key])


def _limits(cdict: dict, n: int, ctrl_path: Path) -> Limits:
    lim = cdict.get("limits", {}) or {}
    if not isinstance(lim, dict):
        raise ConfigError(f"{ctrl_path}.limits: expected a mapping")
    return Limits.from_dict(lim, n, f"{ctrl_path}.limits")


def _bus_section(d: dict, where: str) -> dict:
    bus = d.get("bus", {"interface": "auto"}) or {"interface": "auto"}
    if not isinstance(bus, dict) or "interface" not in bus:
        raise ConfigError(f"{where}.bus: expected a mapping with an 'interface' key")
    fd = bus.get("fd", False)
    if not isinstance(fd, bool):
        raise ConfigError(f"{where}.bus.fd: expected true or false, got {fd!r}")
    for key in ("bitrate", "data_bitrate"):
        v = bus.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or v <= 0):
            raise ConfigError(f"{where}.bus.{key}: expected a bit rate in bit/s > 0, got {v!r}")
    if bus.get("data_bitrate") is not None and not fd:
        raise ConfigError(f"{where}.bus.data_bitrate: a data-phase bit rate needs fd: true")
    sec = bus.get("secoc")
    if sec is not None:
        if not isinstance(sec, dict) or not isinstance(sec.get("key_file"), str) or set(sec) - {"key_file"}:
            raise ConfigError(f"{where}.bus.secoc: expected {{key_file: PATH}} (a key of `hil keygen`), got {sec!r}")
        if not fd:
            raise ConfigError(f"{where}.bus.secoc: authenticated commands need fd: true (the 9-byte trailer fits "
                              f"the FD frames; on classic CAN it would need a frame of its own per period, "
                              f"docs/canfd.md)")
    if fd and bus.get("data_bitrate") is not None and bus["data_bitrate"] < bus.get("bitrate", 1_000_000):
        raise ConfigError(f"{where}.bus.data_bitrate: {bus['data_bitrate']:g} bit/s is below the nominal "
                          f"bitrate {bus.get('bitrate', 1_000_000):g} bit/s")
    return bus


def load_experiment(name: str | Path) -> Experiment:
    path = resolve_config_path(name).resolve()
    return experiment_from_dict(load_experiment_dict(path), path)


def experiment_from_dict(d: dict, path: Path) -> Experiment:
    """The experiment of mapping `d` (as load_experiment_dict returns it: `rig` and
    `controller_file` absolute, `base:` merged) named after `path`; hil/sweep.py builds each
    case this way from the base experiment's mapping with the case's overrides."""
    d = copy.deepcopy(d)
    where = str(path)
    kind = d.get("kind", "tendon")
    if kind not in ("tendon", "maglev"):
        raise ConfigError(f"{where}.kind: unknown rig kind {kind!r} (known: tendon, maglev)")
    rig_path = (path.parent / require(d, "rig", where, str)).resolve()
    ctrl_path = (path.parent / require(d, "controller_file", where, str)).resolve()
    rig_dict = _with_overrides(load_yaml(rig_path), d, "rig_overrides", rig_path, where)
    if rig_dict.get("kind", kind) != kind:
        raise ConfigError(f"{rig_path}: a {rig_dict.get('kind')!r} rig file in a {kind!r} experiment")
    if kind == "maglev":
        from hil.maglev import load_maglev_experiment
        cdict = _with_overrides(load_yaml(ctrl_path), d, "controller_overrides", ctrl_path, where)
        run = RunSettings.from_dict(d.get("run", {}) or {}, f"{where}.run")
        return load_maglev_experiment(path, d, rig_dict, cdict, ctrl_path, rig_path, run, _bus_section(d, where))
    tend = rig_dict.get("tendons")
    if isinstance(tend, dict) and isinstance(tend.get("tendon_curve"), str):
        # a calibrated curve replaces the rig's s2, s3 (the rig's other tendon keys stay)
        tend.update({k: v for k, v in load_curve_file(tend.pop("tendon_curve"), f"{where}: rig tendons.tendon_curve")
                     .items() if k != "source"})
    cdict = _with_overrides(load_yaml(ctrl_path), d, "controller_overrides", ctrl_path, where)
    cmodel = cdict.get("model")
    if isinstance(cmodel, dict) and isinstance(cmodel.get("tendon_curve"), str):
        cmodel["tendon_curve"] = load_curve_file(cmodel["tendon_curve"], f"{where}: controller model.tendon_curve")
    no_extra_keys(cdict, {"description", "model", "hardware", "laws", "limits"}, str(ctrl_path))
    model = ControllerModel.from_dict(require(cdict, "model", str(ctrl_path), dict), f"{ctrl_path}.model")
    hardware = Hardware.from_dict(cdict.get("hardware", {}) or {}, model.m, f"{ctrl_path}.hardware")
    laws = require(cdict, "laws", str(ctrl_path), dict)
    law = require(d, "controller", where, str)
    if law not in REGISTRY:
        raise ConfigError(f"{where}.controller: unknown law {law!r} (known: {sorted(REGISTRY)})")
    traj = trajectory_from_dict(require(d, "trajectory", where, dict), model.n, f"{where}.trajectory")
    run = RunSettings.from_dict(d.get("run", {}) or {}, f"{where}.run")
    bus = _bus_section(d, where)
    exp = Experiment(path=path, name=str(d.get("name", path.stem)), rig_path=rig_path, rig_dict=rig_dict,
                     controller_path=ctrl_path, law=law, laws=laws, model=model, hardware=hardware,
                     trajectory=traj, run=run, bus=dict(bus), raw=d,
                     limits=_limits(cdict, model.n, ctrl_path))
    return exp

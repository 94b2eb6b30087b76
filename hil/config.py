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
import dataclasses
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from psfb_hil.hil.rigs import DEFAULT_KIND, RigKind, rig_kind
from psfb_hil.hil.supervisor import Limits, SupervisionSettings, Supervisor
from psfb_hil.models.validate import ConfigError, as_float, no_extra_keys, require

PACINGS = ("lockstep", "realtime")


def packaged_configs_dir() -> Path:
    return Path(str(resources.files("psfb_hil.configs")))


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


@dataclass(frozen=True)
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
        kw: dict = {}
        if "mode" in d:
            if d["mode"] not in ("tuned", "plain"):
                raise ConfigError(f"{where}.mode: expected tuned or plain, got {d['mode']!r}")
            kw["mode"] = d["mode"]
        if "priority" in d:
            kw["priority"] = int(as_float(d["priority"], f"{where}.priority", nonneg=True))
            if kw["priority"] > 99:
                raise ConfigError(f"{where}.priority: SCHED_FIFO priorities are 1..99, got {kw['priority']}")
        if d.get("cpu") is not None:
            kw["cpu"] = int(as_float(d["cpu"], f"{where}.cpu", nonneg=True))
        for key in ("lock_memory", "gc_freeze"):
            if key in d:
                if not isinstance(d[key], bool):
                    raise ConfigError(f"{where}.{key}: expected true or false")
                kw[key] = d[key]
        if "timer_slack_ns" in d:
            kw["timer_slack_ns"] = int(as_float(d["timer_slack_ns"], f"{where}.timer_slack_ns", positive=True))
        if "cpu_dma_latency_us" in d:
            v = d["cpu_dma_latency_us"]
            kw["cpu_dma_latency_us"] = None if v is None else int(as_float(v, f"{where}.cpu_dma_latency_us", nonneg=True))
        if "spin_s" in d:
            kw["spin_s"] = as_float(d["spin_s"], f"{where}.spin_s", nonneg=True)
            if kw["spin_s"] > 0.01:
                raise ConfigError(f"{where}.spin_s: {kw['spin_s']} s of spinning per period is not a spin")
        return cls(**kw)


@dataclass(frozen=True)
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
        kw: dict = {}
        if d.get("realtime") is not None:
            if not isinstance(d["realtime"], dict):
                raise ConfigError(f"{where}.realtime: expected a mapping")
            kw["realtime"] = RealtimeSettings.from_dict(d["realtime"], f"{where}.realtime")
        if d.get("supervision") is not None:
            if not isinstance(d["supervision"], dict):
                raise ConfigError(f"{where}.supervision: expected a mapping")
            kw["supervision"] = SupervisionSettings.from_dict(d["supervision"], f"{where}.supervision")
        for key in ("duration_s", "period_s", "watchdog_s", "lockstep_timeout_s",
                    "startup_timeout_s", "sensor_timeout_s", "tx_queue_full_s"):
            if key in d:
                kw[key] = as_float(d[key], f"{where}.{key}", positive=True)
        if "pacing" in d:
            kw["pacing"] = d["pacing"]
        if "command_delay_periods" in d:
            kw["command_delay_periods"] = d["command_delay_periods"]
        out = cls(**kw)
        out.validate(where)
        return out

    def replace(self, where: str = "run", **changes) -> "RunSettings":
        """These settings with `changes` (dataclasses.replace), validated again."""
        out = dataclasses.replace(self, **changes)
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


@dataclass(frozen=True)
class Experiment:
    """One experiment of any rig kind: `kind` (hil/rigs/) knows its model, hardware, laws,
    cores, codec, plots and results; this class holds the validated files and delegates.
    Frozen: a changed experiment is `exp.replace(...)` / `exp.with_run(...)` /
    `exp.with_overrides(...)`, each validated again."""

    path: Path
    kind: RigKind
    name: str
    rig_path: Path
    rig_dict: dict
    controller_path: Path
    law: str
    laws: dict
    model: Any                       # the kind's controller model (ControllerModel, MaglevModel)
    hardware: Any                    # the kind's sensors and actuators (Hardware, MaglevHardware)
    trajectory: Any                  # a Trajectory (tendon), the validated mapping (maglev: one GapTrajectory per law)
    run: RunSettings
    bus: dict
    raw: dict = field(repr=False, default_factory=dict)
    limits: Limits = field(default_factory=Limits)

    @property
    def registry(self) -> dict:
        """This kind's laws by registry name."""
        return self.kind.laws

    @property
    def dbc_names(self) -> tuple[str, str]:
        return self.kind.dbc_names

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
        from psfb_hil.drivers.secoc import protected_offsets
        return protected_offsets(codec.frames, list(codec.layout.command_messages) + ["CTRL_AmpEnable"])

    def supervisor(self, codec) -> Supervisor:
        from psfb_hil.hil.control_core import sensor_cycles
        return Supervisor(self.run.supervision, self.limits, self.run.period_s, sensor_cycles(codec, self.run.period_s),
                          timeouts_active=self.run.pacing == "realtime")

    # the kind's parts (hil/rigs/<kind>.py)
    def step_limits(self, codec) -> dict:
        """Largest raw step per period of each position signal (FrameClassifier "implausible")."""
        return self.kind.step_limits(self, codec)

    def make_rig_core(self):
        return self.kind.make_rig_core(self)

    def make_controller_core(self, law_name: str | None = None):
        return self.kind.make_controller_core(self, law_name)

    def summary_line(self, s: dict) -> str:
        return self.kind.summary_line(s)

    def plot(self, out: Path, res: dict, title: str, truth: dict | None = None) -> list:
        return self.kind.plot(self, out, res, title, truth)

    def rig_params(self):
        return self.kind.rig_params(self)

    def controller_codec(self, channel: str | None = None):
        """The controller side's frame codec: the layout of this rig, the controller's
        own view of the sensors and actuators (the hardware section)."""
        return self.kind.controller_codec(self, channel)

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
        return self.kind.make_law(self, law or self.law)

    def replace(self, **changes) -> "Experiment":
        """This experiment with `changes` (dataclasses.replace); a changed `laws`, `raw` or
        `model` is validated when the law is built (make_law), a changed `run` by with_run."""
        return dataclasses.replace(self, **changes)

    def with_run(self, **changes) -> "Experiment":
        """This experiment with run settings `changes` (e.g. period_s), validated again."""
        return self.replace(run=self.run.replace(**changes))

    def with_overrides(self, controller=None, duration=None, pacing=None) -> "Experiment":
        """The command line's --controller, --duration, --pacing applied and validated."""
        law, run = self.law, {}
        if controller is not None:
            if controller not in self.registry:
                raise ConfigError(f"--controller: unknown law {controller!r} for the {self.kind} rig "
                                  f"(known: {sorted(self.registry)})")
            law = controller
        if duration is not None:
            if duration <= 0:
                raise ConfigError(f"--duration: must be > 0, got {duration}")
            run["duration_s"] = float(duration)
        if pacing is not None:
            run["pacing"] = pacing
            if pacing == "realtime":
                run["command_delay_periods"] = 1
        return self.replace(law=law, run=self.run.replace(**run))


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


def limits_of(cdict: dict, n: int, ctrl_path: Path, cls: type[Limits] = Limits) -> Limits:
    """The controller file's `limits:` section (n: links or axes of its position range)."""
    lim = cdict.get("limits", {}) or {}
    if not isinstance(lim, dict):
        raise ConfigError(f"{ctrl_path}.limits: expected a mapping")
    return cls.from_dict(lim, n, f"{ctrl_path}.limits")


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
    kind = rig_kind(d.get("kind", DEFAULT_KIND), f"{where}.kind")
    rig_path = (path.parent / require(d, "rig", where, str)).resolve()
    ctrl_path = (path.parent / require(d, "controller_file", where, str)).resolve()
    rig_dict = _with_overrides(load_yaml(rig_path), d, "rig_overrides", rig_path, where)
    if rig_dict.get("kind", kind.name) != kind.name:
        raise ConfigError(f"{rig_path}: a {rig_dict.get('kind')!r} rig file in a {kind.name!r} experiment")
    cdict = _with_overrides(load_yaml(ctrl_path), d, "controller_overrides", ctrl_path, where)
    run = RunSettings.from_dict(d.get("run", {}) or {}, f"{where}.run")
    return kind.load(path, d, rig_dict, cdict, ctrl_path, rig_path, run, _bus_section(d, where))

"""Rig kinds: what the layers above ask of a kind of rig, and the registry of the kinds.

Everything above `hil/rigs/` (the commands, the orchestration, the sweep, the monitor) asks
the experiment's `RigKind` object; no code outside this package tests a kind's name. A
kind is one object (python-can's backend table is the model: a name maps to a module and a
class, imported when first asked for):

    name, law_label, dbc_names     "tendon", "law", ("tendon_rig", "tendon_rig_fd")
    capabilities                   {"continuous", "analyze", "replay", "calibrate", "sweep", "faults"}
    load(...)                      the kind's part of the experiment: model, hardware, laws, limits
    rig_params / make_rig_core     the virtual rig's plant and its node core
    controller_codec / make_law / make_controller_core / step_limits
    summary_line / plot / describe the one-line result, the PNGs, the busload header
    sweep_metrics / case_metrics   the sweep's metric names and one case's metrics
    monitor_view                   the live monitor's columns, decoding and page figures

Adding a kind: docs/architecture.md "Adding a rig kind".
"""
from __future__ import annotations

import abc
import importlib
from pathlib import Path
from typing import Any

from psfb_hil.models.errors import ConfigError

# hil.config.Experiment, which holds its kind; not imported here (hil.config imports this package)
Experiment = Any

# name -> "module:Class"; imported when first asked for (adding a kind adds one line here)
RIG_KINDS: dict[str, str] = {
    "tendon": "psfb_hil.hil.rigs.tendon:TendonKind",
    "maglev": "psfb_hil.hil.rigs.maglev:MaglevKind",
}
DEFAULT_KIND = "tendon"

CAPABILITIES = ("continuous", "analyze", "replay", "calibrate", "sweep", "faults")

_loaded: dict[str, "RigKind"] = {}


def rig_kind(name: str, where: str = "kind") -> "RigKind":
    """The kind registered under `name` (one ConfigError line for an unknown one)."""
    if name not in RIG_KINDS:
        raise ConfigError(f"{where}: unknown rig kind {name!r} (known: {', '.join(RIG_KINDS)})")
    if name not in _loaded:
        module, _, cls = RIG_KINDS[name].partition(":")
        _loaded[name] = getattr(importlib.import_module(module), cls)()
    return _loaded[name]


def kinds_with(capability: str) -> list[str]:
    """The names of the kinds that have `capability`."""
    return [k for k in RIG_KINDS if capability in rig_kind(k).capabilities]


class RigKind(abc.ABC):
    """One kind of rig. Stateless: one instance per kind (`rig_kind(name)`)."""

    name: str
    law_label: str = "law"                  # "unknown {law_label} 'x'" in messages
    dbc_names: tuple[str, str]              # classic CAN, CAN FD (bus.fd)
    capabilities: frozenset[str] = frozenset()
    plot_needs_truth: bool = False          # the PNGs of a bus run are redrawn with the rig's truth

    def __str__(self) -> str:               # f"... the {exp.kind} rig"
        return self.name

    def __repr__(self) -> str:
        return f"<rig kind {self.name}>"

    # ---------------------------------------------------------------- laws
    @property
    def laws(self) -> dict[str, type]:
        """This kind's laws by registry name (controllers.base.REGISTRY serves every kind)."""
        import psfb_hil.controllers  # noqa: F401  (registration of every law)
        from psfb_hil.controllers.base import REGISTRY
        return {k: v for k, v in REGISTRY.items() if getattr(v, "rig_kind", DEFAULT_KIND) == self.name}

    def check_law(self, law: str, where: str) -> str:
        """`law`, if it is one of this kind's (else one ConfigError line naming the known ones)."""
        if law not in self.laws:
            raise ConfigError(f"{where}: unknown {self.law_label} {law!r} (known: {sorted(self.laws)})")
        return law

    def require(self, capability: str, what: str, path: Path | None = None) -> None:
        """One ConfigError line when this kind lacks `capability` (e.g. `hil analyze` on a maglev)."""
        if capability not in self.capabilities:
            have = " and ".join(kinds_with(capability)) or "no"
            name = f"{path.name} is a {self.name} experiment; " if path is not None else ""
            raise ConfigError(f"{what}: {name}`{what.split(':')[0]}` works on the {have} rigs only")

    # ---------------------------------------------------------------- loading
    @abc.abstractmethod
    def load(self, path: Path, d: dict, rig_dict: dict, cdict: dict, ctrl_path: Path, rig_path: Path,
             run, bus: dict) -> Experiment:
        """The experiment of mapping `d` (files read and merged by hil.config): model,
        hardware, laws, trajectory and limits validated for this kind."""

    # ---------------------------------------------------------------- rig side
    @abc.abstractmethod
    def rig_params(self, exp: Experiment) -> Any:
        """The virtual rig's true plant parameters (the rig file)."""

    @abc.abstractmethod
    def make_rig_core(self, exp: Experiment) -> Any:
        """The virtual rig node's core (virtual_rig/rig_core.py RigCore)."""

    # ---------------------------------------------------------------- controller side
    @abc.abstractmethod
    def controller_codec(self, exp: Experiment, channel: str | None = None) -> Any:
        """The controller's frame codec (its own view of the sensors and actuators)."""

    @abc.abstractmethod
    def make_law(self, exp: Experiment, law: str) -> Any:
        """Law `law` built from the experiment's gains, model and trajectory."""

    @abc.abstractmethod
    def make_controller_core(self, exp: Experiment, law: str | None = None) -> Any:
        """The controller node's core (hil/control_core.py ControllerCoreBase)."""

    @abc.abstractmethod
    def step_limits(self, exp: Experiment, codec) -> dict:
        """{(message, signal): (largest raw step per period, wire bits or None)}: the
        plausibility check of drivers/frames.py FrameClassifier."""

    # ---------------------------------------------------------------- results
    @abc.abstractmethod
    def summary_line(self, s: dict) -> str:
        """The one-line result of a run's summary."""

    @abc.abstractmethod
    def plot(self, exp: Experiment, out: Path, res: dict, title: str, truth: dict | None = None) -> list:
        """The run's PNGs under `out`; returns their paths."""

    @abc.abstractmethod
    def describe(self, exp: Experiment) -> str:
        """What the rig's frames carry, for `hil busload`'s header."""

    # ---------------------------------------------------------------- sweep
    @abc.abstractmethod
    def sweep_metrics(self, base: dict) -> list[str]:
        """The metric names of one case (without hil/sweep_run.py's COMMON ones), `base` being
        the sweep's base experiment mapping."""

    @abc.abstractmethod
    def case_metrics(self, res: dict, settle_s: float, rig, ctrl) -> tuple[dict, bool]:
        """(this kind's metrics of one finished case, whether every value stayed finite)."""

    default_metric: str = ""                # the sweep's summary metric without compare/criterion
    box_metrics: tuple[str, ...] = ()       # the box plot's metrics of a random sweep

    # ---------------------------------------------------------------- monitor
    @abc.abstractmethod
    def monitor_view(self, exp: Experiment, codec) -> "MonitorView":
        """The live monitor's per-period columns, decoding and figures for this kind."""


class MonitorView(abc.ABC):
    """What hil/monitor.py and hil/monitor_page.py ask of a kind."""

    cols: dict[str, str]                    # per-period column -> unit, in order ("t" first)
    rig_status_extra: tuple[str, ...] = ()  # RIG_Status fields shown on the page beside the common ones

    @abc.abstractmethod
    def phys(self, message: str, sig: str, raw: int) -> float:
        """A sensor or command signal's physical value, with the controller's scalings."""

    @abc.abstractmethod
    def row(self, t: float, current: dict, commands: dict) -> tuple:
        """One period's row (the values of `cols`) from the period's latest signal values."""

    @abc.abstractmethod
    def figures(self, src, fig, lines, exp) -> list:
        """The page's Bokeh figures of the rows in ColumnDataSource `src` (`fig(title, unit)`
        and `lines(f, src, cols, labels, dashes)` are hil/monitor_page.py's helpers)."""

"""The shape of the code (docs/architecture.md), checked on the source text:

- no import circle among the project's modules, counting every import a module makes,
  at its top or inside a function (a lazy import hides a circle, it does not remove it);
- no rig-kind name compared or looked up outside hil/rigs/ (everything above asks the kind);
- hil/cli.py is only the entry point (< 100 lines); each command is hil/commands/<verb>.py
  with add_parser and run;
- one law registry: every law of every kind in controllers.base.REGISTRY, each a law of a
  registered kind;
- the IntEnums of the wire codes equal the DBC's VAL_ tables (checked at load as well).
"""
from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

from conftest import ROOT

PACKAGES = ("hil", "drivers", "controllers", "virtual_rig", "models")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(["psfb_hil", *parts])] = f
    return out


def _imports(mod: str, path: Path, known: set[str]) -> set[str]:
    """The project modules `mod` imports anywhere in its text (`from a.b import c` counts a.b.c
    when that is a module, else a.b)."""
    got = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:                   # relative: from the module's package (`from . import x`)
                pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
                for _ in range(node.level - 1):
                    pkg = pkg.rpartition(".")[0]
                base = f"{pkg}.{base}" if base else pkg
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        for n in names:
            while n and n not in known:
                n = n.rpartition(".")[0]
            if n and n != mod and not mod.startswith(n + "."):      # a package's own __init__ is not a dependency
                got.add(n)
    return got


def import_graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {m: _imports(m, p, known) for m, p in mods.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of `graph` (its modules in order), or None."""
    colour: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        colour[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if colour.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if colour.get(n) is None:
                c = visit(n)
                if c:
                    return c
        stack.pop()
        colour[m] = 2
        return None

    for m in sorted(graph):
        if colour.get(m) is None:
            c = visit(m)
            if c:
                return c
    return None


def test_no_import_circle_among_the_project_modules():
    graph = import_graph()
    assert len(graph) > 60 and sum(len(v) for v in graph.values()) > 150       # the graph is the real one
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph) or [])


def test_every_import_goes_through_the_one_namespace():
    """The project's packages are imported as psfb_hil.<folder> only: a top-level `import hil`
    or `from models import ...` would load a second copy of the module from a checkout (and
    fail from the wheel, which holds psfb_hil alone)."""
    top = set(PACKAGES) | {"dbc", "configs"}
    offenders = []
    for path in sorted([*ROOT.glob("*/**/*.py")]):
        if path.relative_to(ROOT).parts[0] in ("psfb_hil", "runs", "test-artifacts", "build"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module else [])
            offenders += [f"{path.relative_to(ROOT)}:{node.lineno}" for n in names if n.partition(".")[0] in top]
    assert offenders == []


def test_the_relative_imports_are_in_the_graph():
    graph = import_graph()
    assert "psfb_hil.controllers.fsfb" in graph["psfb_hil.controllers"]     # `from . import ... fsfb ...`


def test_the_cycle_finder_finds_a_circle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def _kind_names() -> set[str]:
    from psfb_hil.hil.rigs import RIG_KINDS
    return set(RIG_KINDS)


def test_no_rig_kind_name_is_tested_outside_hil_rigs():
    """A kind's name may appear in text (messages, docs) but is never compared with, looked
    up or branched on above hil/rigs/ (controllers/ registers each law under its kind)."""
    kinds = _kind_names()
    offenders = []
    for mod, path in _modules().items():
        if mod.startswith(("psfb_hil.hil.rigs", "psfb_hil.controllers")):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Compare):
                consts = [c for c in [node.left, *node.comparators] if isinstance(c, ast.Constant)]
                consts += [e for c in node.comparators if isinstance(c, (ast.Tuple, ast.List, ast.Set))
                           for e in c.elts if isinstance(e, ast.Constant)]
                if any(c.value in kinds for c in consts):
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert offenders == []


def test_cli_is_only_the_entry_point_and_each_command_is_a_module():
    assert len((ROOT / "hil" / "cli.py").read_text().splitlines()) < 100
    from psfb_hil.hil.commands import VERBS
    for verb in VERBS:
        mod = importlib.import_module(f"psfb_hil.hil.commands.{verb}")
        assert callable(mod.add_parser) and callable(mod.run), verb


def test_one_law_registry_serves_every_kind():
    import psfb_hil.controllers  # noqa: F401
    from psfb_hil.controllers.base import REGISTRY
    from psfb_hil.hil.rigs import rig_kind
    kinds = _kind_names()
    assert {cls.rig_kind for cls in REGISTRY.values()} == kinds
    for name in kinds:
        laws = rig_kind(name).laws
        assert laws and all(REGISTRY[k] is v for k, v in laws.items())
    assert set().union(*(rig_kind(k).laws for k in kinds)) == set(REGISTRY)


@pytest.mark.parametrize("name", sorted(["tendon", "maglev"]))
def test_each_kind_implements_the_whole_interface(name):
    from psfb_hil.hil.rigs import CAPABILITIES, RigKind, rig_kind
    kind = rig_kind(name)
    assert isinstance(kind, RigKind) and not type(kind).__abstractmethods__
    assert kind.capabilities <= set(CAPABILITIES) and kind.default_metric in kind.sweep_metrics({})


def test_wire_enums_equal_every_dbc_and_a_differing_table_is_refused(tmp_path):
    import cantools

    from psfb_hil.drivers.codes import CtrlState, Fault, check_dbc
    from psfb_hil.drivers.frames import dbc_path, load_database
    from psfb_hil.models.errors import ConfigError
    for name in ("tendon_rig", "tendon_rig_fd", "maglev", "maglev_fd"):
        db = load_database(name)                      # checked at load
        assert {int(k): str(v) for k, v in db.get_message_by_name("CTRL_Status")
                .get_signal_by_name("Fault").choices.items()} == {int(f): f.name for f in Fault}
    text = dbc_path("tendon_rig").read_text()
    bad = text.replace('7 "SAFE_STOP"', '7 "SAFE_HALT"', 1)
    assert bad != text
    p = tmp_path / "bad.dbc"
    p.write_text(bad)
    with pytest.raises(ConfigError, match=r"CTRL_Status.State differs .* CtrlState"):
        check_dbc(cantools.database.load_file(str(p)), p.name)
    assert CtrlState.SAFE_STOP == 7


def test_config_is_frozen_and_overrides_are_validated_again():
    import dataclasses

    from psfb_hil.hil.config import load_experiment
    from psfb_hil.models.errors import ConfigError
    exp = load_experiment("tendon-2link-4motor")
    with pytest.raises(dataclasses.FrozenInstanceError):
        exp.run.period_s = 0.002                      # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        exp.law = "psfb"                              # type: ignore[misc]
    fast = exp.with_run(period_s=0.0005)
    assert fast.run.period_s == 0.0005 and exp.run.period_s == 0.001
    with pytest.raises(ConfigError, match="run.period_s: 0.5 s is not a control period"):
        exp.with_run(period_s=0.5)
    with pytest.raises(ConfigError, match="command_delay_periods: a real-time rig"):
        exp.with_overrides(pacing="realtime").with_run(command_delay_periods=0)


@pytest.mark.parametrize("config", ["tendon-2link-4motor", "tendon-2link-6tendon", "maglev-zd1"])
def test_every_codec_has_the_shape_the_shared_cores_ask_for(config):
    """drivers.frames.RigCodec: the shared cores take the amplifier axes from the codec and the
    DBC's numbered signals, not from a tendon layout (the maglev's layout has no `m`)."""
    import dataclasses
    from psfb_hil.drivers.frames import RigCodec
    from psfb_hil.drivers.maglev import MaglevLayout
    from psfb_hil.hil.config import load_experiment
    assert "m" not in {f.name for f in dataclasses.fields(MaglevLayout)}
    exp = load_experiment(config)
    ctrl, rig = exp.make_controller_core(), exp.make_rig_core()
    for codec in (ctrl.codec, rig.codec):
        for name in ("frames", "layout", "axes", "channel", "message", "command_codes_into"):
            assert hasattr(codec, name), (config, name)
    assert set(RigCodec.__annotations__) == {"frames", "layout", "axes", "channel"}
    axes = ctrl.codec.axes
    assert axes == rig.n_axes == (1 if exp.kind.name == "maglev" else exp.model.m)
    frame = ctrl.enable_frame(True)
    vals = ctrl.codec.frames.db.decode_message(frame.arbitration_id, frame.data)
    assert [vals[f"Enable_{i + 1}"] for i in range(axes)] == [1] * axes
    assert sum(v for k, v in vals.items() if k.startswith("Enable_")) == axes     # the unused ones stay 0

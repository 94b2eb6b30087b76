"""Sweep specs (`hil sweep SPEC.yaml`): a base experiment, axes, pairing; expanded into cases.

A spec (configs/sweeps/*.yaml; docs/sweep.md):

    base: tendon-2link-4motor          # any experiment config (a path, relative to the spec, or a packaged name)
    duration_s: 20                     # optional: run.duration_s of every case
    settle_s: 5                        # metrics are taken from this time on
    pairing: product                   # how the grid axes combine: product | zip
    samples: 500                       # draws of the random axes (every grid combination sees the same draws)
    seed: 2016
    axes:
      - {key: controller, values: [psfb, pid]}                          # grid: literal values
      - {key: gains.KL, values: [100, 250, 500]}
      - {keys: [rig.actuators.inertia_kg_m2], scale: true, values: [0.7, 1.3]}   # factors of the base value
      - {name: estimate, scale: true, cases: [{label: none}, {label: "M^ -20 %", set: {controller.model.mass_kg: 0.8}}]}
      - {key: rig.links.params, dist: uniform, low: 0.7, high: 1.3, scale: true, per_element: true}
    criterion: {metric: rms_error_deg_max, below: 0.05}

Dotted keys:
- `controller` is the law (a registry name); `controller.X.Y` is key X.Y of the controller
  file (the experiment's `controller_overrides`), e.g. `controller.model.mass_kg`;
- `rig.X.Y`: the rig file (`rig_overrides`), i.e. the virtual rig's true plant;
- `gains.X`: gain X of the case's law (the experiment's `gains` overrides);
- `run.X`, `trajectory.X`: those sections of the experiment.

A key must exist in the base: in its files, or as a field the loader fills with a default
(e.g. `run.sensor_timeout_s`, the maglev model's `inductance_h`). With `scale: true` a value
is a factor of the base value: every number of a list or of a mapping (e.g. all of
`rig.links.params`) is multiplied, strings are kept. A random axis draws one factor (or
value) shared by every element of its keys, or with `per_element: true` one per element;
`elements: N` turns a scalar base value into N elements first (e.g. one inertia per motor).

Cases are ordered draw by draw, the grid combinations inside each draw, so `--limit N`
takes whole draws, and every law of a `controller` axis sees the same draws. A case is a
plain dict (picklable, JSON): the resolved experiment mapping with its overrides, keyed by
the hash of that mapping and of the base's rig and controller file contents.
"""
from __future__ import annotations

import copy
import difflib
import hashlib
import itertools
import json
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path

import numpy as np
import yaml

from psfb_hil.hil.config import (_with_overrides, experiment_from_dict, load_experiment_dict, load_yaml,
                                 resolve_config_path)
from psfb_hil.hil.rigs import DEFAULT_KIND
from psfb_hil.models.validate import ConfigError

SPEC_KEYS = {"description", "base", "duration_s", "settle_s", "pairing", "samples", "seed", "axes",
             "criterion", "compare"}
AXIS_KEYS = {"name", "key", "keys", "values", "cases", "scale", "dist", "low", "high", "mean", "std",
             "per_element", "elements"}
DISTS = ("uniform", "normal", "loguniform")
SECTIONS = {"rig": "rig_overrides", "controller": "controller_overrides", "gains": "gains", "run": "run",
            "trajectory": "trajectory"}


@dataclass
class Axis:
    name: str
    keys: list[str]
    kind: str                           # grid | cases | random
    scale: bool = False
    values: list = field(default_factory=list)        # grid: values; cases: [(label, {key: value})]
    dist: str = ""
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    per_element: bool = False
    elements: int | None = None


@dataclass
class Spec:
    path: Path
    base_path: Path
    base: dict                          # the base experiment mapping (load_experiment_dict)
    axes: list[Axis]
    pairing: str = "product"
    samples: int = 0
    seed: int = 0
    duration_s: float | None = None
    settle_s: float = 0.0
    criterion: dict | None = None
    compare: str | None = None
    description: str = ""
    kind: str = DEFAULT_KIND             # the base experiment's rig kind (hil/rigs/)

    @property
    def grid_axes(self) -> list[Axis]:
        return [a for a in self.axes if a.kind != "random"]

    @property
    def random_axes(self) -> list[Axis]:
        return [a for a in self.axes if a.kind == "random"]


def _num(val, where: str) -> float:
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise ConfigError(f"{where}: expected a number, got {val!r}")
    return float(val)


def _axis(a, i: int, where: str) -> Axis:
    w = f"{where}.axes[{i}]"
    if not isinstance(a, dict):
        raise ConfigError(f"{w}: expected a mapping, got {type(a).__name__}")
    extra = set(a) - AXIS_KEYS
    if extra:
        raise ConfigError(f"{w}: unknown key {sorted(extra)[0]!r} (known: {sorted(AXIS_KEYS)})")
    if "key" in a and "keys" in a:
        raise ConfigError(f"{w}: give 'key' or 'keys', not both")
    keys = [a["key"]] if "key" in a else a.get("keys")
    kinds = [k for k in ("values", "cases", "dist") if k in a]
    if len(kinds) != 1:
        raise ConfigError(f"{w}: give exactly one of 'values' (grid), 'cases' (list of overrides) "
                          f"or 'dist' (random), got {kinds or 'none'}")
    kind = {"values": "grid", "cases": "cases", "dist": "random"}[kinds[0]]
    if kind != "cases":
        if not isinstance(keys, list) or not keys or not all(isinstance(k, str) and k for k in keys):
            raise ConfigError(f"{w}: 'key' (a dotted key) or 'keys' (a list of them) is required")
    elif keys is not None:
        raise ConfigError(f"{w}: a 'cases' axis names its keys inside each case's 'set'")
    scale = a.get("scale", False)
    if not isinstance(scale, bool):
        raise ConfigError(f"{w}.scale: expected true or false, got {scale!r}")
    name = a.get("name") or (",".join(keys) if keys else f"axis{i}")
    if not isinstance(name, str):
        raise ConfigError(f"{w}.name: expected a string, got {name!r}")
    ax = Axis(name=name, keys=list(keys or []), kind=kind, scale=scale)
    if kind == "grid":
        vals = a["values"]
        if not isinstance(vals, list) or not vals:
            raise ConfigError(f"{w}.values: expected a non-empty list, got {vals!r}")
        if scale:
            vals = [_num(v, f"{w}.values[{j}]") for j, v in enumerate(vals)]
        ax.values = vals
    elif kind == "cases":
        cases = a["cases"]
        if not isinstance(cases, list) or not cases:
            raise ConfigError(f"{w}.cases: expected a non-empty list, got {cases!r}")
        out = []
        for j, c in enumerate(cases):
            wc = f"{w}.cases[{j}]"
            if not isinstance(c, dict) or not set(c) <= {"label", "set"}:
                raise ConfigError(f"{wc}: expected a mapping with 'label' and 'set'")
            sets = c.get("set") or {}
            if not isinstance(sets, dict) or not all(isinstance(k, str) for k in sets):
                raise ConfigError(f"{wc}.set: expected a mapping of dotted keys to values")
            if scale:
                sets = {k: _num(v, f"{wc}.set.{k}") for k, v in sets.items()}
            out.append((str(c.get("label", j)), dict(sets)))
        labels = [lab for lab, _ in out]
        if len(set(labels)) != len(labels):
            raise ConfigError(f"{w}.cases: labels must be distinct, got {labels}")
        ax.values = out
    else:
        dist = a["dist"]
        if dist not in DISTS:
            raise ConfigError(f"{w}.dist: expected one of {DISTS}, got {dist!r}")
        ax.dist = dist
        for k in ("low", "high", "mean", "std"):
            if k in a:
                setattr(ax, k, _num(a[k], f"{w}.{k}"))
        if dist in ("uniform", "loguniform"):
            if ax.low is None or ax.high is None or not ax.low < ax.high:
                raise ConfigError(f"{w}: a {dist} axis needs low < high, got low {ax.low}, high {ax.high}")
            if dist == "loguniform" and ax.low <= 0:
                raise ConfigError(f"{w}.low: a loguniform axis needs low > 0, got {ax.low}")
        else:
            if ax.mean is None or ax.std is None or ax.std <= 0:
                raise ConfigError(f"{w}: a normal axis needs mean and std > 0")
            if ax.low is None or ax.high is None or not ax.low < ax.high:
                raise ConfigError(f"{w}: a normal axis needs bounds low < high (draws are clipped to them)")
        pe = a.get("per_element", False)
        if not isinstance(pe, bool):
            raise ConfigError(f"{w}.per_element: expected true or false, got {pe!r}")
        ax.per_element = pe
        if "elements" in a:
            n = a["elements"]
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise ConfigError(f"{w}.elements: expected a positive integer, got {n!r}")
            ax.elements = n
    return ax


def load_spec(path: str | Path) -> Spec:
    """The spec at `path`, checked to the last key: every case is built (experiment and law)
    before anything runs, so a bad spec fails with one line (ConfigError, exit 2)."""
    p = Path(path)
    if not p.is_file():
        from psfb_hil.hil.config import packaged_configs_dir
        name = str(path) if str(path).endswith(".yaml") else f"{path}.yaml"
        packaged = packaged_configs_dir() / "sweeps" / name
        if "/" in str(path) or not packaged.is_file():
            known = sorted(q.stem for q in (packaged_configs_dir() / "sweeps").glob("*.yaml"))
            raise ConfigError(f"{path}: no such sweep spec (packaged: {', '.join(known)})")
        p = packaged
    d = load_yaml(p)
    w = str(p)
    if not isinstance(d, dict):
        raise ConfigError(f"{w}: expected a mapping")
    extra = set(d) - SPEC_KEYS
    if extra:
        raise ConfigError(f"{w}: unknown key {sorted(extra)[0]!r} (known: {sorted(SPEC_KEYS)})")
    if not isinstance(d.get("base"), str):
        raise ConfigError(f"{w}.base: required: the base experiment (a config name or path)")
    local = (p.parent / d["base"])
    base_path = local.resolve() if local.is_file() else resolve_config_path(d["base"]).resolve()
    base = load_experiment_dict(base_path)
    axes_raw = d.get("axes")
    if not isinstance(axes_raw, list) or not axes_raw:
        raise ConfigError(f"{w}.axes: expected a non-empty list of axes")
    axes = [_axis(a, i, w) for i, a in enumerate(axes_raw)]
    names = [a.name for a in axes]
    if len(set(names)) != len(names):
        raise ConfigError(f"{w}.axes: axis names must be distinct, got {names}")
    spec = Spec(path=p.resolve(), base_path=base_path, base=base, axes=axes,
                description=str(d.get("description", "")).strip(), kind=str(base.get("kind", DEFAULT_KIND)))
    spec.pairing = d.get("pairing", "product")
    if spec.pairing not in ("product", "zip"):
        raise ConfigError(f"{w}.pairing: expected product or zip, got {spec.pairing!r}")
    if spec.pairing == "zip":
        lens = {a.name: len(a.values) for a in spec.grid_axes}
        if len(set(lens.values())) > 1:
            raise ConfigError(f"{w}.pairing: zip needs grid axes of equal length, got {lens}")
    if spec.random_axes:
        n = d.get("samples")
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigError(f"{w}.samples: random axes need samples: a positive integer, got {n!r}")
        spec.samples = n
        seed = d.get("seed")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ConfigError(f"{w}.seed: random axes need a fixed integer seed, got {seed!r}")
        spec.seed = seed
    elif "samples" in d:
        raise ConfigError(f"{w}.samples: given but no axis is random")
    if "duration_s" in d:
        spec.duration_s = _num(d["duration_s"], f"{w}.duration_s")
        if spec.duration_s <= 0:
            raise ConfigError(f"{w}.duration_s: must be > 0")
    spec.settle_s = _num(d.get("settle_s", 0.0), f"{w}.settle_s")
    if spec.settle_s < 0:
        raise ConfigError(f"{w}.settle_s: must be >= 0")
    crit = d.get("criterion")
    if crit is not None:
        if (not isinstance(crit, dict) or not isinstance(crit.get("metric"), str)
                or set(crit) - {"metric", "below", "above"} or len(set(crit) & {"below", "above"}) != 1):
            raise ConfigError(f"{w}.criterion: expected {{metric: NAME, below: X}} or {{metric: NAME, above: X}}")
        _num(crit.get("below", crit.get("above")), f"{w}.criterion")
        spec.criterion = dict(crit)
    cmp_ = d.get("compare")
    if cmp_ is not None and not isinstance(cmp_, str):
        raise ConfigError(f"{w}.compare: expected a metric name")
    spec.compare = cmp_
    known = metric_names(spec.kind, spec.base)
    for what, m in (("criterion.metric", (spec.criterion or {}).get("metric")), ("compare", spec.compare)):
        if m is not None and m not in known:
            raise ConfigError(f"{w}.{what}: unknown metric {m!r} (known: {', '.join(known)})")
    return spec


# every case's metrics besides its kind's (hil/sweep_run.py's module docstring)
COMMON = ("fault", "diverged", "periods", "sim_s", "wall_s", "setup_s", "metrics_s", "error")


def metric_names(kind: str, base: dict) -> list[str]:
    """Every metric of a case of rig kind `kind` (hil/rigs/), `base` the sweep's base experiment."""
    from psfb_hil.hil.rigs import rig_kind
    return rig_kind(kind).sweep_metrics(base) + list(COMMON)


# --- the base's resolved view: what a dotted key refers to ------------------------------------

def _field_value(obj, key: str):
    """A loader-filled field of `obj` (a dataclass or a plain object), dataclasses as dicts."""
    if is_dataclass(obj) and key in {f.name for f in fields(obj)}:
        v = getattr(obj, key)
    elif not is_dataclass(obj) and hasattr(obj, key) and not callable(getattr(obj, key)):
        v = getattr(obj, key)
    else:
        raise KeyError(key)
    if is_dataclass(v):
        return {f.name: _plain(getattr(v, f.name)) for f in fields(v)}
    return _plain(v)


def _plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _lookup(tree, parts: list[str]):
    for p in parts:
        if not isinstance(tree, dict) or p not in tree:
            raise KeyError(p)
        tree = tree[p]
    return tree


class BaseView:
    """The base experiment seen through its files and its loaded objects, per law."""

    def __init__(self, spec: Spec):
        self.spec = spec
        self._exp = {}
        ctrl_path = Path(spec.base["controller_file"])
        # the controller mapping as the loader merges it (curve file references resolved)
        self.cdict = _with_overrides(load_yaml(ctrl_path), spec.base, "controller_overrides", ctrl_path,
                                     str(spec.base_path))

    def experiment(self, law: str):
        if law not in self._exp:
            d = copy.deepcopy(self.spec.base)
            with_law(d, law)
            self._exp[law] = experiment_from_dict(d, self.spec.base_path)
        return self._exp[law]

    def value(self, key: str, law: str, where: str):
        """The base value of dotted `key` for a case running `law`; ConfigError if absent."""
        head, *rest = key.split(".")
        if head not in SECTIONS:
            raise ConfigError(f"{where}: key {key!r}: unknown section {head!r} (known: {', '.join(SECTIONS)})")
        if head == "controller" and not rest:
            return self.spec.base.get("controller")
        if not rest:
            raise ConfigError(f"{where}: key {key!r}: name a key inside the {head} section, e.g. {head}.X")
        exp = self.experiment(law)
        trees = {"rig": (exp.rig_dict, None), "controller": (self.cdict, exp.model if rest[0] == "model" else None),
                 "gains": (exp.gains(law), None), "run": (self.spec.base.get("run") or {}, exp.run),
                 "trajectory": (self.spec.base.get("trajectory") or {}, None)}
        tree, obj = trees[head]
        try:
            return copy.deepcopy(_lookup(tree, rest))
        except KeyError:
            pass
        sub = rest[1:] if head == "controller" else rest
        if obj is not None and len(sub) >= 1:
            try:
                return copy.deepcopy(_lookup(_field_value(obj, sub[0]), sub[1:]) if len(sub) > 1
                                     else _field_value(obj, sub[0]))
            except (KeyError, TypeError):
                pass
        near = [f"{head}.{n}" for n in _near(tree, rest)]
        hint = f" (did you mean {', '.join(near)}?)" if near else ""
        raise ConfigError(f"{where}: key {key!r} is not in the base config {self.spec.base_path.name}{hint}")


def _near(tree, parts: list[str]) -> list[str]:
    """Close spellings of the first key of `parts` that is missing."""
    for i, p in enumerate(parts):
        if not isinstance(tree, dict):
            return []
        if p not in tree:
            got = difflib.get_close_matches(p, [str(k) for k in tree], n=3)
            return [".".join(parts[:i] + [g]) for g in got]
        tree = tree[p]
    return []


def with_law(d: dict, law: str) -> None:
    """Experiment mapping `d` set to run `law`: the base's `gains:` overrides belong to the
    base's law and are dropped for another (as load_experiment_dict does for a `base:` file)."""
    if law != d.get("controller"):
        d.pop("gains", None)
        d["controller"] = law


# --- values -----------------------------------------------------------------------------

def _expanded(ax: Axis, base):
    """A random axis's base value with `elements: N`: a scalar becomes N equal elements."""
    if ax.kind == "random" and ax.elements and _leaves(base) == 1 and not isinstance(base, (list, dict)):
        return [base] * ax.elements
    return base


def _leaves(v) -> int:
    if isinstance(v, bool) or isinstance(v, str) or v is None:
        return 0
    if isinstance(v, (int, float)):
        return 1
    if isinstance(v, list):
        return sum(_leaves(x) for x in v)
    if isinstance(v, dict):
        return sum(_leaves(x) for k, x in v.items())
    return 0


def _map_leaves(v, f, it):
    """`v` with every numeric leaf x replaced by f(x, next(it)) (strings, bools kept)."""
    if isinstance(v, bool) or isinstance(v, str) or v is None:
        return v
    if isinstance(v, (int, float)):
        return f(float(v), next(it))
    if isinstance(v, list):
        return [_map_leaves(x, f, it) for x in v]
    if isinstance(v, dict):
        return {k: _map_leaves(x, f, it) for k, x in v.items()}
    return v


def apply_value(base, draw, scale: bool, where: str):
    """The value for a key: `draw` (a number or a list of one number per numeric leaf of
    `base`) as a factor (scale) or as the value itself."""
    n = _leaves(base)
    if n == 0:
        if scale:
            raise ConfigError(f"{where}: scale: the base value {base!r} has no number to scale")
        return draw
    draws = list(draw) if isinstance(draw, (list, tuple, np.ndarray)) else [draw] * n
    if len(draws) != n:
        raise ConfigError(f"{where}: {len(draws)} values for {n} numbers of the base value")
    op = (lambda x, d: float(x * d)) if scale else (lambda x, d: float(d))
    return _map_leaves(base, op, iter(draws))


def _set(d: dict, key: str, value) -> None:
    head, *rest = key.split(".")
    node = d.setdefault(SECTIONS[head], {})
    if node is None:
        node = d[SECTIONS[head]] = {}
    for p in rest[:-1]:
        nxt = node.get(p)
        if not isinstance(nxt, dict):
            nxt = node[p] = {}
        node = nxt
    node[rest[-1]] = value


# --- expansion ----------------------------------------------------------------------------

def _draws(spec: Spec, view: BaseView) -> list[dict]:
    """Per draw: {axis name: list of factors/values per key} for the random axes."""
    if not spec.random_axes:
        return [{}]
    rng = np.random.default_rng(spec.seed)
    law0 = spec.base.get("controller")
    cols = {}
    for ax in spec.random_axes:
        sizes = []
        for key in ax.keys:
            base = _expanded(ax, view.value(key, law0, f"{spec.path.name}: axis {ax.name!r}"))
            sizes.append(_leaves(base) if ax.per_element else 0)
        total = sum(sizes) or 1            # shared: one draw for every element of every key
        if ax.dist == "uniform":
            x = rng.uniform(ax.low, ax.high, size=(spec.samples, total))
        elif ax.dist == "loguniform":
            x = np.exp(rng.uniform(np.log(ax.low), np.log(ax.high), size=(spec.samples, total)))
        else:
            x = np.clip(rng.normal(ax.mean, ax.std, size=(spec.samples, total)), ax.low, ax.high)
        cols[ax.name] = (x, sizes)
    out = []
    for i in range(spec.samples):
        row = {}
        for name, (x, sizes) in cols.items():
            parts, j = [], 0
            for s in sizes:
                parts.append(x[i, j:j + s].tolist() if s else [float(x[i, 0])])
                j += s
            row[name] = parts
        out.append(row)
    return out


def _grid(spec: Spec) -> list[list[tuple[Axis, int]]]:
    axes = spec.grid_axes
    if not axes:
        return [[]]
    idx = [[(a, j) for j in range(len(a.values))] for a in axes]
    if spec.pairing == "zip":
        return [list(c) for c in zip(*idx)]
    return [list(c) for c in itertools.product(*idx)]


def _label(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return str(v) if not isinstance(v, (list, dict)) else json.dumps(v, separators=(",", ":"))


def file_digest(spec: Spec) -> str:
    h = hashlib.sha256()
    for key in ("rig", "controller_file"):
        h.update(Path(spec.base[key]).read_bytes())
    return h.hexdigest()


def case_hash(experiment: dict, settle_s: float, files: str) -> str:
    blob = json.dumps({"experiment": experiment, "settle_s": settle_s, "files": files},
                      sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def expand(spec: Spec, limit: int | None = None, check: bool = True) -> list[dict]:
    """Every case of the spec (the first `limit` with --limit), each checked by building its
    experiment and law (ConfigError on the first that cannot be built)."""
    view = BaseView(spec)
    files = file_digest(spec)
    draws = _draws(spec, view)
    combos = _grid(spec)
    cases = []
    for i, draw in enumerate(draws):
        for combo in combos:
            if limit is not None and len(cases) >= limit:
                return cases
            cases.append(_case(spec, view, files, len(cases), i if spec.random_axes else None, draw, combo, check))
    return cases


def _case(spec: Spec, view: BaseView, files: str, index: int, draw_i, draw: dict, combo, check: bool) -> dict:
    where = f"{spec.path.name}: case {index}"
    d = copy.deepcopy(spec.base)
    d.pop("name", None)
    labels, sets = {}, []                 # sets: (key, value or factor, scale, axis)
    for ax, j in combo:
        if ax.kind == "grid":
            labels[ax.name] = _label(ax.values[j])
            sets += [(k, ax.values[j], ax.scale, ax) for k in ax.keys]
        else:
            lab, kv = ax.values[j]
            labels[ax.name] = lab
            sets += [(k, v, ax.scale, ax) for k, v in kv.items()]
    law = next((v for k, v, _, _ in sets if k == "controller"), d.get("controller"))
    if not isinstance(law, str):
        raise ConfigError(f"{where}: controller: expected a law name, got {law!r}")
    for ax in spec.random_axes:
        for key, vals in zip(ax.keys, draw[ax.name]):
            sets.append((key, vals if ax.per_element else vals[0], ax.scale, ax))
        flat = [round(x, 4) for vals in draw[ax.name] for x in vals]
        flat = flat if ax.per_element else flat[:1]
        labels[ax.name] = _label(flat[0] if len(flat) == 1 else flat)
    with_law(d, law)                      # the law first: a gains key is looked up in the case's law
    for key, v, scale, ax in sets:
        if key == "controller":
            if scale:
                raise ConfigError(f"{where}: axis {ax.name!r}: the law cannot be scaled")
            continue
        base = _expanded(ax, view.value(key, law, f"{spec.path.name}: axis {ax.name!r}"))
        value = apply_value(base, v, scale, f"{spec.path.name}: axis {ax.name!r}, key {key!r}") \
            if (scale or _leaves(base) and ax.kind == "random") else v
        _set(d, key, value)
    d["run"] = dict(d.get("run") or {}, pacing="lockstep")
    if spec.duration_s is not None:
        d["run"]["duration_s"] = spec.duration_s
    if check:
        try:
            exp = experiment_from_dict(d, spec.base_path)
            exp.make_law()
            exp.rig_params()
        except ConfigError as exc:
            raise ConfigError(f"{where} ({', '.join(f'{k}={v}' for k, v in labels.items())}): {exc}") from exc
    for k in ("rig", "controller_file"):
        d[k] = str(d[k])
    h = case_hash(d, spec.settle_s, files)
    return {"index": index, "hash": h, "draw": draw_i, "labels": labels, "law": law, "kind": spec.kind,
            "config_path": str(spec.base_path), "experiment": d, "settle_s": spec.settle_s}


def case_yaml(case: dict) -> str:
    """The case as an experiment file `hil sim --config` runs (rig/controller paths absolute)."""
    d = dict(case["experiment"])
    d["name"] = f"sweep-case-{case['hash']}"
    head = (f"# sweep case {case['index']} ({case['hash']}) of {case['config_path']}\n"
            f"# axes: {json.dumps(case['labels'])}\n")
    return head + yaml.safe_dump(d, sort_keys=False)

"""Run a benchmark's measuring function again on another build of the project, in a child
process, so that a speed-up is a ratio measured in one run of the benchmark:

* `--reference`: this very tree with `NUMBA_DISABLE_JIT=1` (every kernel is then the same
  Python function, uncompiled: the interpreted path that still exists);
* `--baseline REV`: the project as it was at git revision REV (default: the last commit
  before the compiled core, whose numeric core was interpreted numpy), checked out into a
  temporary `git worktree` and imported from there.

The measuring function must be importable as `benchmarks.<module>.<name>` in both trees or,
for a baseline tree that lacks the module, be self-contained: it is sent to the child as the
source of this tree's module file and run there with that tree first on sys.path.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEFORE_COMPILED_CORE = "74ca12b"     # "Review: hil/faults.sensor_set_times ..." (interpreted core)

_CHILD = r"""
import json, os, re, sys
root, module_file, func, args = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
sys.path.insert(0, root)
src = open(module_file).read()
if not os.path.isdir(os.path.join(root, "psfb_hil")):     # a tree from before the one import namespace:
    src = re.sub(r"\bpsfb_hil\.", "", src)                # its packages were top-level (hil, models, ...)
ns = {"__name__": "_bench_child", "__file__": module_file}
exec(compile(src, module_file, "exec"), ns)
print("@@RESULT@@" + json.dumps(ns[func](*args)))
"""


def run_in(root: Path, module_file: Path, func: str, args: list, env_extra: dict | None = None) -> dict:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    env.update(env_extra or {})
    r = subprocess.run([sys.executable, "-c", _CHILD, str(root), str(module_file), func, json.dumps(args)],
                       cwd=root, env=env, capture_output=True, text=True)
    for line in r.stdout.splitlines():
        if line.startswith("@@RESULT@@"):
            return json.loads(line[len("@@RESULT@@"):])
    raise RuntimeError(f"benchmark child in {root} failed (exit {r.returncode}): "
                       f"{(r.stderr.strip().splitlines() or ['?'])[-1]}")


def reference(module_file: Path, func: str, args: list) -> dict:
    return run_in(ROOT, module_file, func, args, {"NUMBA_DISABLE_JIT": "1"})


def baseline(rev: str, module_file: Path, func: str, args: list) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="psfb-baseline-"))
    tree = tmp / "tree"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(tree), rev], check=True)
    try:
        return run_in(tree, module_file, func, args)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=False)
        subprocess.run(["rm", "-rf", str(tmp)], check=False)


def columns(measure, module_file: Path, args_full: list, args_small: list, ref: bool, base) -> dict:
    """{"compiled": measure(*args_full)} plus "uncompiled" (--reference) and "at REV"
    (--baseline; "" means BEFORE_COMPILED_CORE) measured by children on args_small."""
    cols = {"compiled": measure(*args_full)}
    if ref:
        cols["uncompiled"] = reference(module_file, measure.__name__, args_small)
    if base is not None:
        rev = base or BEFORE_COMPILED_CORE
        cols[f"at {rev}"] = baseline(rev, module_file, measure.__name__, args_small)
    return cols


def add_switches(ap) -> None:
    ap.add_argument("--reference", action="store_true", help="also the kernels uncompiled")
    ap.add_argument("--baseline", nargs="?", const="", default=None, metavar="REV",
                    help="also the project at git revision REV (default: before the compiled core)")

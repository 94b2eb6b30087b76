"""The one entry point of the compiled numeric core (issue 16, DESIGN.md "The numeric core").

Every per-period kernel of the project (plant right-hand sides and RK4 periods, each law's
sampled step and continuous right-hand side, frame pack/unpack with the E2E CRC) is a plain
Python function decorated with `@kernel`. The decorator is numba's `njit(cache=True)`:

* a kernel is written once, on flat arrays and scalars, without objects or dicts, so that
  numba compiles it; where the equations must also run on complex128 (complex-step
  derivatives: `hil analyze`, the identity tests) the kernel is written type-generic
  (`np.cos`, `np.exp` on scalars, comparisons on `.real`), and numba compiles one
  specialisation per argument type from the same source;
* the machine code is cached on disk (`~/.cache/psfb-hil/numba/<source stamp>`, or under
  $PSFB_KERNEL_CACHE), in a directory named by a hash of every project source, so only the
  first process after any change compiles, and a cached kernel never outlives a change of a
  kernel it calls in another file; `warm_up()` compiles (or loads) every registered
  kernel up front and says so in one line when it had to compile;
* `NUMBA_DISABLE_JIT=1` (numba's own switch) turns every kernel into the very same Python
  function, uncompiled; `py(kernel)` gives that function explicitly (`.py_func`). There is
  no second implementation of any equation set.
"""
from __future__ import annotations

import sys
import time
from typing import Any, Callable

import numba
import numpy as np

# numba's own "off" switch (NUMBA_DISABLE_JIT=1): decorators then return the function itself
JIT_ENABLED = not getattr(numba.config, "DISABLE_JIT")      # set from the environment at import

PACKAGES = ("models", "controllers", "drivers", "virtual_rig", "hil")


def source_stamp() -> str:
    """A hash of the project's Python sources that define or call kernels (every file whose text
    says `kernel`, and all of models/, whose constants kernels freeze at compile time).

    numba keys a cached kernel on its own file only, but a kernel compiled here carries the
    machine code of every kernel it calls, often from other files (a rig kernel calls the
    plant's RK4): after an edit or a `git pull` such a cache would silently run the old
    equations. So the whole cache lives in a directory named by this stamp: any change of any
    source starts a fresh one. The command-line layer (hil/cli.py, hil/commands/) defines and
    freezes no kernel and is left out, so editing a command does not recompile."""
    import hashlib
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            rel = f.relative_to(root).as_posix()
            if rel == "hil/cli.py" or rel.startswith("hil/commands/"):
                continue
            text = f.read_bytes()
            if pkg == "models" or b"kernel" in text:
                h.update(str(f.relative_to(root)).encode())
                h.update(text)
    return h.hexdigest()[:16]


def _cache_dir() -> str:
    """$PSFB_KERNEL_CACHE (default ~/.cache/psfb-hil/numba) / <source stamp>; older stamps but the
    three newest are removed."""
    import os
    import shutil
    from pathlib import Path
    base = Path(os.environ.get("PSFB_KERNEL_CACHE") or Path.home() / ".cache" / "psfb-hil" / "numba")
    here = base / source_stamp()
    try:
        here.mkdir(parents=True, exist_ok=True)
        old = sorted((d for d in base.iterdir() if d.is_dir() and d != here), key=lambda d: d.stat().st_mtime)
        for d in old[:-3]:
            shutil.rmtree(d, ignore_errors=True)
        os.utime(here)
    except OSError:
        pass                      # unwritable: numba then says so once per kernel and compiles
    return str(here)


if JIT_ENABLED:
    # read by numba when each @kernel is decorated (its cache locator), so it must be set here,
    # before any kernel module is imported
    CACHE_DIR = _cache_dir()
    setattr(numba.config, "CACHE_DIR", CACHE_DIR)

_WARMUPS: list[tuple[str, Callable[[], None]]] = []


def kernel(fn=None, **options):
    """`@kernel` / `@kernel(fastmath=False, ...)`: numba.njit with the on-disk cache.

    fastmath stays off: the compiled kernels must give the interpreted results to rounding
    (tests compare them), and error_model='numpy' makes a division by zero give inf/nan like
    numpy instead of raising (the supervisor catches the non-finite output)."""
    opts: dict[str, Any] = {"cache": True, "error_model": "numpy"}
    opts.update(options)

    def wrap(f):
        return numba.njit(**opts)(f)
    return wrap(fn) if fn is not None else wrap


def py(k):
    """The uncompiled Python function of a kernel (itself when JIT is disabled)."""
    return getattr(k, "py_func", k)


def register_warmup(name: str, fn: Callable[[], None]) -> None:
    """Register a callable that runs a family of kernels once on representative arguments of
    every type they are used with (float64, and complex128 where complex steps are taken)."""
    _WARMUPS.append((name, fn))


def _compiled_signatures() -> int:
    total = 0
    for mod in list(sys.modules.values()):
        for obj in list(getattr(mod, "__dict__", {}).values()):
            if isinstance(obj, numba.core.registry.CPUDispatcher):
                total += len(obj.signatures)
    return total


def cache_misses() -> int:
    """Kernel specialisations compiled in this process (not loaded from the cache)."""
    total = 0
    for mod in list(sys.modules.values()):
        for obj in list(getattr(mod, "__dict__", {}).values()):
            if isinstance(obj, numba.core.registry.CPUDispatcher):
                total += sum(obj.stats.cache_misses.values())
    return total


def warm_up(stream=sys.stderr, quiet: bool = False) -> dict:
    """Compile or load every registered kernel family now, not inside the first period.

    Prints one line when anything had to be compiled (a fresh clone, or a changed source):
    `compiling numeric kernels (first run, cached afterwards): 14.2 s`. Returns
    {"seconds", "compiled", "families"}."""
    if not JIT_ENABLED:
        return {"seconds": 0.0, "compiled": 0, "families": 0}
    t0 = time.perf_counter()
    misses0 = cache_misses()
    announced = False
    for name, fn in list(_WARMUPS):
        before = cache_misses()
        t1 = time.perf_counter()
        fn()
        if not quiet and not announced and cache_misses() > before and time.perf_counter() - t1 > 0.5:
            print("compiling numeric kernels (first run after a change; cached afterwards) ...",
                  file=stream, flush=True)
            announced = True
    compiled = cache_misses() - misses0
    dt = time.perf_counter() - t0
    if compiled and not quiet:
        print(f"compiled {compiled} kernel specialisations in {dt:.1f} s "
              f"(cached in {getattr(numba.config, 'CACHE_DIR')} for the next run)", file=stream, flush=True)
    return {"seconds": dt, "compiled": compiled, "families": len(_WARMUPS)}


class Pack:
    """Arrays of one dtype laid out in one flat buffer, with a table of (offset, d0, d1, d2).

    A fused step kernel that took its parameters as tuples of arrays spent more time in numba's
    argument unboxing (~0.2 us per array, ~50 arrays) than in its arithmetic; it takes a pack as
    two arguments (`buf`, `tab`) instead and rebuilds views with `vec`, `mat`, `cube` (free in
    compiled code). `views[k]` is the k-th array as a view of the buffer: writing to it changes
    what the kernel sees."""

    def __init__(self, arrays, dtype=np.float64):
        arrays = [np.asarray(a, dtype=dtype) for a in arrays]
        self.tab = np.zeros((len(arrays), 4), dtype=np.int64)
        off = 0
        for k, a in enumerate(arrays):
            if a.ndim > 3:
                raise ValueError("Pack holds arrays of up to 3 dimensions")
            shape = a.shape + (0,) * (3 - a.ndim)
            self.tab[k] = (off, *shape) if a.ndim else (off, 1, 0, 0)
            off += a.size
        self.buf = np.zeros(max(off, 1), dtype=dtype)
        self.views = []
        for k, a in enumerate(arrays):
            o = int(self.tab[k, 0])
            v = self.buf[o:o + a.size].reshape(a.shape)
            v[...] = a
            self.views.append(v)


@kernel
def vec(buf, tab, k):
    """Entry k of a Pack as a 1-D view."""
    o = tab[k, 0]
    return buf[o:o + tab[k, 1]]


@kernel
def mat(buf, tab, k):
    """Entry k of a Pack as a 2-D view."""
    o = tab[k, 0]
    return buf[o:o + tab[k, 1] * tab[k, 2]].reshape((tab[k, 1], tab[k, 2]))


@kernel
def cube(buf, tab, k):
    """Entry k of a Pack as a 3-D view."""
    o = tab[k, 0]
    return buf[o:o + tab[k, 1] * tab[k, 2] * tab[k, 3]].reshape((tab[k, 1], tab[k, 2], tab[k, 3]))

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
CONFIG = ROOT / "configs" / "tendon-2link-4motor.yaml"


def changed_gains(exp, law: str, change: dict) -> dict:
    """A copy of the law's gains with keys set (value) or removed (value None)."""
    import copy
    g = copy.deepcopy(exp.gains(law))
    for k, v in change.items():
        if v is None:
            g.pop(k, None)
        else:
            g[k] = v
    return g


def pytest_sessionstart(session):
    """Compile (or load) every numeric kernel once, here, before any test starts a `hil`
    process: after a source change the first process would otherwise compile for a minute
    and print its one "compiling" line into a test that reads stderr (models/jit.py)."""
    from hil.kernels import ensure_compiled
    ensure_compiled()

import os
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
CONFIG = ROOT / "configs" / "tendon-2link-4motor.yaml"

# Bus tests run udp_multicast inside a private network namespace (hil/bus.py netns_flags).
# Where none can be made they skip, and under PSFB_REQUIRE_NETNS=1 (.ci/run: CI runs as
# root) they fail instead, as PSFB_REQUIRE_SOCKETCAN=1 does for tests/test_socketcan.py.
REQUIRE_NETNS = "PSFB_REQUIRE_NETNS"
NETNS_MISSING = ("cannot create a private network namespace (needs unshare and ip; "
                 "`unshare -n` as root, else `unshare -rn` with unprivileged user namespaces)")


def netns_required() -> bool:
    return os.environ.get(REQUIRE_NETNS) == "1"


def netns_works() -> bool:
    from psfb_hil.hil.bus import private_netns_works
    return bool(shutil.which("unshare") and shutil.which("ip") and private_netns_works())


def needs_netns(fn):
    """Decorator for a test that needs a private network namespace: marks it `netns`; it
    skips where none can be made, or fails there under PSFB_REQUIRE_NETNS=1
    (pytest_runtest_setup below)."""
    fn = pytest.mark.netns(fn)
    return pytest.mark.skipif(not netns_required() and not netns_works(), reason=NETNS_MISSING)(fn)


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """Under PSFB_REQUIRE_NETNS=1 every test marked `netns` fails (instead of skipping) where
    no private network namespace can be made. This runs before pytest's own skipif check, so
    it also covers tests that carry their own skipif on private_netns_works()."""
    if item.get_closest_marker("netns") is not None and netns_required() and not netns_works():
        pytest.fail(f"{REQUIRE_NETNS}=1: {NETNS_MISSING}", pytrace=False)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (the OS's choice)."""
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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
    from psfb_hil.hil.kernels import ensure_compiled
    ensure_compiled()

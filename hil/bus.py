"""Bus factory over python-can, and the loopback hub used when no vcan0 exists.

The `bus:` section is passed to `can.Bus(**section)`, so every interface python-can
knows works (socketcan, udp_multicast, virtual, remote, pcan, kvaser, ...).
`interface: auto` means: socketcan on vcan0 if that interface exists; else, for the commands
that start both nodes (`hil run`, `hil demo`), udp_multicast inside a private network
namespace they create (`auto_transport`); else a python-can-remote hub bound to 127.0.0.1
(started by `hil run`/`hil demo`, or by `hil hub` for two terminals, and what `resolve_auto`
and `open_bus` give a single node), so every frame stays on this machine.
"""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import can

from psfb_hil.models.errors import NodeError
from psfb_hil.models.validate import ConfigError


class BusError(NodeError):
    """A bus that cannot be opened or used (one clear line, exit code 3)."""


HUB_HOST = "127.0.0.1"
DEFAULT_HUB_PORT = 54701


def vcan0_exists() -> bool:
    return Path("/sys/class/net/vcan0").exists()


def resolve_auto(bus_cfg: dict, hub_port: int | None = None) -> dict:
    """Turn `interface: auto` into a concrete section (others are returned unchanged)."""
    if bus_cfg.get("interface") != "auto":
        return dict(bus_cfg)
    if vcan0_exists():
        return {"interface": "socketcan", "channel": "vcan0"}
    return {"interface": "remote", "channel": f"ws://{HUB_HOST}:{hub_port or DEFAULT_HUB_PORT}/"}


# interfaces that carry CAN FD frames without being asked (python-can's virtual bus, the
# python-can-remote hub); the others take `fd=True` (socketcan, udp_multicast, pcan, kvaser, ...)
FD_WITHOUT_FLAG = ("virtual", "remote")
CANFD_MTU = 72


def for_experiment(bus_cfg: dict, exp_bus: dict) -> dict:
    """The transport `bus_cfg` opened for an experiment whose own bus section is `exp_bus`:
    with `fd: true` there, the transport is opened for CAN FD frames too."""
    cfg = dict(bus_cfg)
    if exp_bus.get("fd") and cfg.get("interface") not in FD_WITHOUT_FLAG:
        cfg["fd"] = True
    return cfg


def _check_fd_mtu(cfg: dict) -> None:
    """A SocketCAN interface must have the CAN FD MTU (72) to send FD frames; the kernel would
    refuse each send with EINVAL. One line that says how to set it."""
    ch = str(cfg.get("channel", ""))
    try:
        mtu = int(Path(f"/sys/class/net/{ch}/mtu").read_text())
    except (OSError, ValueError):
        return
    if mtu != CANFD_MTU:
        raise BusError(f"cannot open bus socketcan:{ch} for CAN FD: its MTU is {mtu} (classic CAN only); "
                       f"`ip link set {ch} mtu {CANFD_MTU}` (with the interface down on real hardware, "
                       f"and an FD-capable controller with a data bit rate)")


def describe(bus_cfg: dict) -> str:
    return f"{bus_cfg.get('interface')}:{bus_cfg.get('channel', '')}"


def open_bus(bus_cfg: dict) -> can.BusABC:
    cfg = dict(bus_cfg)
    if cfg.get("interface") == "auto":
        cfg = resolve_auto(cfg)
    iface = cfg.get("interface")
    if not isinstance(iface, str):
        raise ConfigError(f"bus.interface: expected a string, got {iface!r}")
    if iface not in can.VALID_INTERFACES:
        raise ConfigError(f"bus.interface: unknown python-can interface {iface!r} "
                          f"(known: {', '.join(sorted(can.VALID_INTERFACES))})")
    cfg.setdefault("receive_own_messages", False)
    if iface == "udp_multicast":
        cfg.setdefault("channel", "239.74.163.2")
        cfg.setdefault("port", 43113)
    if iface == "socketcan" and cfg.get("fd"):
        _check_fd_mtu(cfg)
    try:
        return can.Bus(**cfg)
    except (can.CanError, OSError, ValueError, TypeError, ImportError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise BusError(f"cannot open bus {describe(cfg)}: {msg}") from exc


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HUB_HOST, 0))
        return s.getsockname()[1]


class LoopbackHub:
    """A python-can-remote server on 127.0.0.1 whose clients share one `virtual` bus."""

    def __init__(self, port: int | None = None, log_path: Path | None = None):
        self.port = port or free_port()
        self.log_path = log_path
        self.proc: subprocess.Popen | None = None

    def start(self, timeout_s: float = 10.0) -> "LoopbackHub":
        # a port already taken (another hub, another program) would answer the connection
        # check below while our hub dies on "Address already in use": refuse it first
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # TIME_WAIT leftovers are fine
            try:
                probe.bind((HUB_HOST, self.port))
            except OSError as exc:
                raise BusError(f"loopback hub: {HUB_HOST}:{self.port} is taken ({exc.strerror}); another "
                               f"`hil hub` running? choose another port") from exc
        out = open(self.log_path, "w") if self.log_path else subprocess.DEVNULL
        self.proc = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "hub",
                                      "-H", HUB_HOST, "-p", str(self.port)],
                                     stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     env=dict(os.environ))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise BusError(f"loopback hub exited at start (code {self.proc.returncode}); "
                               f"is python-can-remote installed?")
            try:
                with socket.create_connection((HUB_HOST, self.port), timeout=0.2):
                    return self
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise BusError(f"loopback hub did not listen on {HUB_HOST}:{self.port} within {timeout_s} s")

    @property
    def bus_cfg(self) -> dict:
        return {"interface": "remote", "channel": f"ws://{HUB_HOST}:{self.port}/"}

    def __enter__(self) -> "LoopbackHub":
        return self if self.proc is not None else self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None


# A private network namespace in which udp_multicast is confined to its own loopback.
# As root: a network namespace only (`unshare -n`), so the nodes keep root's capabilities
# over the host's scheduler and memory (SCHED_FIFO, mlockall: what run.realtime asks for;
# inside a user namespace both are refused and the real-time nodes run at normal priority,
# where any other process on the machine can delay a period by tens of ms). Otherwise a
# user + network namespace (`unshare -rn`, no root needed where unprivileged user
# namespaces are enabled).
NETNS_SETUP = ("ip link set lo up && ip link set lo multicast on && "
               "ip route add 224.0.0.0/4 dev lo")
MULTICAST_BUS = {"interface": "udp_multicast", "channel": "239.74.163.2", "port": 43113}
_netns_flags: str | None = None


def _try_netns(flags: str) -> bool:
    try:
        r = subprocess.run(["unshare", flags, "sh", "-c", NETNS_SETUP], stdin=subprocess.DEVNULL,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def netns_flags() -> str | None:
    """'-n' (root: network namespace only), '-rn' (user + network) or None (neither works)."""
    global _netns_flags
    if _netns_flags is None:
        cands = (["-n"] if os.geteuid() == 0 else []) + ["-rn"]
        _netns_flags = next((f for f in cands if _try_netns(f)), "")
    return _netns_flags or None


def private_netns_works() -> bool:
    return netns_flags() is not None


def in_private_netns(cmd: list[str]) -> list[str]:
    """`cmd` run inside a fresh network namespace (see netns_flags) whose lo carries multicast."""
    return ["unshare", netns_flags() or "-rn", "sh", "-c", NETNS_SETUP + ' && exec "$@"', "sh", *cmd]

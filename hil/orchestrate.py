"""Process orchestration: two nodes on one bus, a private namespace, a loopback hub, a monitor
beside a run. `hil run`, `hil demo`, `hil faults`, tests and benchmarks call it directly."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

from psfb_hil.hil.bus import MULTICAST_BUS, BusError, LoopbackHub, describe, private_netns_works, resolve_auto, vcan0_exists
from psfb_hil.hil.config import load_experiment
from psfb_hil.models.errors import FaultStop


def ended_text(exc: BaseException | None) -> str:
    """How a node's run ended, for rig.json / summary.json."""
    if exc is None:
        return "done"
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (SIGINT/SIGTERM)"
    return f"error: {exc}"


def split_injections(specs: list[str] | None) -> tuple[list[str], list[str]]:
    """`hil run --inject` specs for the rig node and for the controller node (law-* kinds)."""
    from psfb_hil.hil.faults import LAW_KINDS
    rig, ctrl = [], []
    for spec in specs or []:
        (ctrl if spec.split("@", 1)[0] in LAW_KINDS else rig).append(spec)
    return rig, ctrl


class ChildProcesses:
    """Named child processes as a context manager: on the way out (done, error, Ctrl-C) every
    child still running is killed and reaped, so no node outlives the run that started it."""

    def __init__(self) -> None:
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, cmd: list[str], **popen) -> subprocess.Popen:
        self.procs[name] = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, **popen)
        return self.procs[name]

    def first_failure(self, poll_s: float = 0.05) -> tuple[str, int] | None:
        """Wait until every child has ended or one has failed: (its name, its exit code) or None."""
        while True:
            for name, p in self.procs.items():
                if p.poll() not in (None, 0):
                    return name, p.returncode
            if all(p.poll() is not None for p in self.procs.values()):
                return None
            time.sleep(poll_s)

    def end(self, grace_s: float = 3.0) -> None:
        """Give the others `grace_s` to notice (and save), then SIGTERM and reap them."""
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and any(p.poll() is None for p in self.procs.values()):
            time.sleep(0.05)
        for p in self.procs.values():
            if p.poll() is None:
                p.terminate()
        for p in self.procs.values():
            p.wait(timeout=10)

    def __enter__(self) -> "ChildProcesses":
        return self

    def __exit__(self, *exc) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()


def node_commands(exp, out: Path, bus_cfg: dict, *, progress: bool, plots: bool,
                  inject: list[str] | None) -> dict[str, list[str]]:
    """The `hil control` and `hil rig` command lines of a two-process run."""
    common = ["--config", str(exp.path), "--bus-json", json.dumps(bus_cfg),
              "--controller", exp.law, "--duration", str(exp.run.duration_s), "--pacing", exp.run.pacing]
    ctrl_cmd = [sys.executable, "-m", "psfb_hil", "control", *common, "--out", str(out)]
    if not plots:
        ctrl_cmd.append("--no-plot")
    rig_cmd = [sys.executable, "-m", "psfb_hil", "rig", *common, "--out", str(out)]
    if progress:
        rig_cmd.append("--progress")
    rig_inj, ctrl_inj = split_injections(inject)
    rig_cmd += [a for spec in rig_inj for a in ("--inject", spec)]
    ctrl_cmd += [a for spec in ctrl_inj for a in ("--inject", spec)]
    return {"control": ctrl_cmd, "rig": rig_cmd}


def run_two_processes(exp_path: str, out: Path, *, controller=None, duration=None, pacing=None,
                      bus_cfg: dict | None = None, progress: bool = True, quiet: bool = False,
                      plots: bool = True, inject: list[str] | None = None) -> dict:
    """Spawn rig and controller as two processes on one bus; supervise; return the summary.
    With `interface: auto` resolving to the loopback hub, the hub is started for the run."""
    from psfb_hil.hil.results import load_summary

    exp = load_experiment(exp_path).with_overrides(controller=controller, duration=duration, pacing=pacing)
    out.mkdir(parents=True, exist_ok=True)
    with ExitStack() as stack:
        if bus_cfg is None:
            bus_cfg = resolve_auto(exp.bus)
            if exp.bus.get("interface") == "auto" and bus_cfg["interface"] == "remote":
                bus_cfg = stack.enter_context(LoopbackHub(log_path=out / "hub.log")).bus_cfg
        children = stack.enter_context(ChildProcesses())
        stderr = subprocess.DEVNULL if quiet else None
        for name, cmd in node_commands(exp, out, bus_cfg, progress=progress, plots=plots, inject=inject).items():
            children.start(name, cmd, stderr=stderr)
        failed = children.first_failure()
        if failed:
            children.end(grace_s=3.0)              # let the other node notice and save
            if failed == ("control", 5) and (out / "summary.json").exists():
                merge_node_outputs(exp, out, bus_cfg, plots)     # rig side and timing up to the fault
                raise FaultStop(f"controller stopped on a fault: {load_summary(out).get('ended')}; "
                                f"results in {out}")
            raise BusError(f"{failed[0]} process exited with code {failed[1]}; partial results in {out}")
    return merge_node_outputs(exp, out, bus_cfg, plots)


def merge_node_outputs(exp, out: Path, bus_cfg: dict, plots: bool) -> dict:
    """summary.json of a two-process run: the controller's, with the rig's (rig.json) and the
    merged timing record (hil/timing.py) added; also after a fault stop (up to the fault)."""
    from psfb_hil.hil.results import load_summary
    summary = load_summary(out)
    rig_json = out / "rig.json"
    if rig_json.exists():
        rig = json.loads(rig_json.read_text())
        summary["rig"] = rig
        summary["deadline_misses"] = rig.get("missed_command_periods")
    truth_file = out / "rig_truth.npz"
    if plots and exp.kind.plot_needs_truth and truth_file.exists() and (out / "results.npz").exists():
        import numpy as np
        # the parameter plot (Fig. 6.6) needs the rig's L(z(t)), B(z(t), i(t)): redrawn here
        exp.plot(out, dict(np.load(out / "results.npz")), f"{exp.name} / {exp.law} (bus, {exp.run.pacing})",
                 dict(np.load(truth_file)))
    timing_file = out / "rig_timing.npz"
    if timing_file.exists() and (out / "results.npz").exists():
        import numpy as np

        from psfb_hil.hil.timing import plot_timing, timing_summary
        rig_t = dict(np.load(timing_file))
        ctrl = dict(np.load(out / "results.npz"))
        summary["timing"] = timing_summary(rig_t, ctrl, exp.run.period_s, exp.run.pacing)
        if plots:
            plot_timing(out / "timing.png", rig_t, ctrl, exp.run.period_s,
                        f"{exp.name} / {exp.law}: timing ({exp.run.pacing}, {describe(bus_cfg)})")
    (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    return summary


def supervisor_cmd(config: str, out: Path, law: str | None, duration: float | None,
                   pacing: str | None, bus_cfg: dict | None, plots: bool = True,
                   inject: list[str] | None = None) -> list[str]:
    cmd = [sys.executable, "-m", "psfb_hil", "run", "--config", str(config), "--out", str(out)]
    if not plots:
        cmd.append("--no-plot")
    for spec in inject or []:
        cmd += ["--inject", spec]
    for flag, val in (("--controller", law), ("--duration", duration), ("--pacing", pacing)):
        if val is not None:
            cmd += [flag, str(val)]
    if bus_cfg is not None:
        cmd += ["--bus-json", json.dumps(bus_cfg)]
    return cmd


def auto_transport(exp) -> tuple[dict | None, bool]:
    """For `interface: auto`: (bus section or None for a hub, whether to use a private netns)."""
    if exp.bus.get("interface") != "auto" or vcan0_exists():
        return resolve_auto(exp.bus), False
    if private_netns_works():
        return dict(MULTICAST_BUS), True
    return None, False


def start_monitor(config: str, log: Path, port: int, law: str | None = None,
                  host: str = "127.0.0.1") -> subprocess.Popen:
    """`hil monitor --follow LOG` beside a run (it only reads the log: no bus, no namespace)."""
    if log.exists():
        log.unlink()                  # the run writes a new one; the monitor must not show the old run
    cmd = [sys.executable, "-m", "psfb_hil", "monitor", "--config", str(config), "--follow", str(log),
           "--host", host, "--port", str(port)] + (["--controller", law] if law else [])
    p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL)
    print(f"[monitor] http://{host}:{port}/ follows {log}", flush=True)
    return p


def stop_monitor(p: subprocess.Popen | None, linger_s: float = 0.0) -> None:
    if p is None:
        return
    if linger_s > 0 and p.poll() is None:
        print(f"[monitor] the run ended; the page stays up {linger_s:g} s more", flush=True)
        try:
            p.wait(timeout=linger_s)
        except subprocess.TimeoutExpired:
            pass
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()

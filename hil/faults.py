"""The fault-injection suite (`hil faults`, issues 6 and 17; docs/safety.md has the tables).

Every scenario runs the rig and the controller as two processes over a real bus
(udp_multicast in a private network namespace, which `hil faults` enters itself), real-time
pacing, injects one fault, and reads back what each node recorded (rig.json, summary.json,
results.npz, rig_truth.npz, rig_timing.npz, both frame logs). Two profiles:
configs/faults-tendon-1khz.yaml (the thesis's experiment at 1 kHz, psfb or pid: the default)
and configs/faults-tendon.yaml (200 Hz, soft PID). The bounds follow from the profile's
period T, command watchdog and sensor timeout (`scenarios`).

Each scenario runs `repeat` times (default 20) and every attempt counts:

    met          detected with the expected fault/reaction, time to safe state within
                 [-T, bound], nothing latched before the fault, no frame lost
    over         detected, but later than its bound
    premature    a fault latched before the injected one began, or another (timing) fault
                 instead of the expected one
    undetected   not detected at all
    no-run       the nodes were not running 120 s after their start (nothing injected)

    time to safe    from the fault (a kill's time, or when an injected condition first held)
                    to the safe state: the rig's amplifiers at zero (watchdog trip or the
                    controller's disable received), or the controller's latched fault for
                    the faults only the controller can see when the rig is gone
    frames lost     frames one node sent up to the fault that the other's log lacks (both
                    directions; a SIGKILLed node's log lacks its last flush interval, 0.1 s,
                    which is then left out of the window: docs/safety.md)
    bad frame       for a corrupted, repeated, implausible or out-of-range frame: the first
                    one was classified within one period of being sent, and no period after
                    the injection was acted on (no law step on the controller, no new
                    set-point on the rig)

A miss (over, premature, undetected) is *explained* only by a measured stall (StallMeter,
drivers/realtime.py, both nodes: every interval a node ran later than its waits asked by more
than 0.5 ms; for the controller also its measured input lag, `input_lag`: how much later than
usual it took each sensor set out of its socket, which a node busy catching up shows and
the StallMeter does not): an over-bound attempt when the two nodes' lateness inside [fault, safe state],
summed (the chain is serial: the sender's lateness delays a frame, the receiver's its check),
is at least the excess over the bound; a premature timing fault when their summed lateness in
the timeout window before it is at least the timeout minus one period (a rig watchdog trip known
only from the controller's relay, the rig killed with its record, is looked for one RIG_Status
cycle further back: the relay comes up to that much later). Explained or not, a miss
is reported and never dropped. The suite passes (exit 0) only if every scenario has >= 95 %
of its attempts met, every miss is explained, and no attempt lost a frame.

All times are CLOCK_MONOTONIC of this host (one clock for every process and namespace).
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from psfb_hil.models.validate import ConfigError

CONFIG = "faults-tendon-1khz"
LAW_KINDS = ("law-nan", "law-raise", "setpoint", "command-range")
MET_FRACTION = 0.95             # of a scenario's attempts, for the suite to pass
STARTUP_S = 120.0               # the harness waits this long for the nodes (run.startup_timeout_s too)


def inject_law(core, specs: list[str]) -> None:
    """Wrap the controller core's law: from run time T it returns NaN or raises."""
    from psfb_hil.virtual_rig.injection import parse_specs
    faults = parse_specs(specs, LAW_KINDS)
    law = core.law
    core.injections = []
    for kind, t0, param in faults:
        if kind == "setpoint":
            if not hasattr(law.traj, "shift_offset"):
                raise ConfigError(f"injection setpoint: the {law.registry_name} law's trajectory has no "
                                  f"link set-point to move (tendon rigs only)")
            # an operator's set-point beyond the link range: link 1's q_d jumps by PARAM rad
            # (default 4) at T; the real link is driven out of its range. The trajectory's own
            # numbers move (the laws' compiled steps read them, not a Python eval)
            jump = 4.0 if param is None else param
            inner = law.step

            def shifted_step(t, meas, _inner=inner, _t0=t0, _jump=jump):
                if t >= _t0 and not core.injections:
                    law.traj.shift_offset(0, _jump)
                    core.injections.append({"kind": "setpoint", "t_run_s": _t0,
                                            "t_start_monotonic": time.monotonic()})
                return _inner(t, meas)
            law.step = shifted_step
    for kind, t0, param in faults:
        if kind == "command-range":
            _inject_command_range(core, t0, 15.0 if param is None else param)
    faults = [f for f in faults if f[0] not in ("setpoint", "command-range")]
    step = law.step                          # the original, or the set-point wrapper above

    def wrapped(t, meas):
        for kind, t0, _ in faults:
            if t >= t0:
                if not core.injections:
                    core.injections.append({"kind": kind, "t_run_s": t0, "t_start_monotonic": time.monotonic()})
                if kind == "law-raise":
                    raise RuntimeError("injected fault: the law raised")
                cmd = step(t, meas)
                cmd.tau = [float("nan")] * len(cmd.tau)
                return cmd
        return step(t, meas)
    law.step = wrapped


def _inject_command_range(core, t0: float, amps: float) -> None:
    """From run time t0 every command frame carries PARAM A (default 15 A, beyond the DBC's
    +-11 A) as motor 1's current, with a valid E2E header: the rig must classify it
    out_of_range and never apply it (its command watchdog then zeroes the amplifiers)."""
    frames = core.codec.frames
    first = core.codec.layout.command_messages[0]
    c = frames[first]
    sig = next(n for n in c.signal_names if n.startswith("Current_"))
    raw = int(round(amps / c.msg.get_signal_by_name(sig).scale))
    inner = core.handle

    def handle(msg, now=None):
        replies = inner(msg, now)
        if replies and core.k is not None and core.k * core.T >= t0 - 1e-12:
            if not core.injections:
                core.injections.append({"kind": "command-range", "t_run_s": t0,
                                        "t_start_monotonic": time.monotonic()})
            out = []
            for r in replies:
                if r.arbitration_id == c.frame_id:
                    d = frames.decode(r.arbitration_id, bytes(r.data))
                    vals = {n: v for n, v in d.values.items() if n not in ("CRC", "Counter")}
                    vals[sig] = raw
                    r = frames.message(first, vals, d.counter)
                out.append(r)
            return out
        return replies
    core.handle = handle


@dataclass(frozen=True)
class Profile:
    """What the bounds follow from: the suite's experiment, read once."""

    config: str
    law: str
    T: float                 # control period
    watchdog_s: float        # the rig's command watchdog
    timeout_s: float         # the controller's sensor timeout (timeout_cycles x sensor cycle)
    slack_s: float
    status_s: float = 0.010  # RIG_Status cycle (10 ms at any rate)
    flush_s: float = 0.1     # FrameLog flush interval (what a SIGKILL may lose)
    secoc: bool = False      # bus.secoc on: the three security scenarios run too

    @property
    def margin_s(self) -> float:
        """A reaction's allowance past its deadline: the <= 1 ms check granularity of the
        waits, or half a period at rates below 1 kHz (1 kHz: 1 ms; 200 Hz: 2.5 ms)."""
        return max(0.001, self.T / 2)


def load_profile(config: str = CONFIG, law: str | None = None) -> Profile:
    from psfb_hil.hil.config import load_experiment
    from psfb_hil.hil.control_core import sensor_cycles
    exp = load_experiment(config)
    if "faults" not in exp.kind.capabilities:
        from psfb_hil.hil.rigs import kinds_with
        raise ConfigError(f"hil faults: {config} is a {exp.kind} experiment; the suite runs on a "
                          f"{' or '.join(kinds_with('faults'))} rig")
    if law is not None:
        exp = exp.with_overrides(controller=law)
    if exp.run.pacing != "realtime":
        raise ConfigError(f"hil faults: {config} has run.pacing {exp.run.pacing!r}; the suite needs realtime")
    if exp.secoc_key_file is not None:
        # checked here, once: a key the nodes cannot read would otherwise end every attempt
        # at its start, each reported as an attack accepted
        from psfb_hil.drivers.secoc import load_key
        load_key(exp.secoc_key_file)
    core = exp.make_controller_core()
    cycles = sensor_cycles(core.codec, exp.run.period_s)
    return Profile(config=str(config), law=exp.law, T=exp.run.period_s, watchdog_s=exp.run.watchdog_s,
                   timeout_s=exp.run.supervision.timeout_cycles * max(cycles.values()),
                   slack_s=exp.limits.slack_s, secoc=exp.secoc_key_file is not None)


@dataclass
class Scenario:
    name: str
    fault: str                         # what the table says
    bound_s: float
    bound_text: str
    rig_inject: list = field(default_factory=list)
    ctrl_inject: list = field(default_factory=list)
    action: str | None = None          # kill-controller, term-controller, kill-rig, term-rig, bus-down
    expect: tuple = ()                 # controller faults that are this fault's detection (supervisor)
    at_s: float = 0.5
    bad_frame: str | None = None       # the frame class a corrupted/repeated/... frame must get
    # periods after the injection's start at which the first bad frame is sent: 1 for a
    # frozen counter (the frame of the period it froze in carries that period's own counter,
    # a valid frame; the next one repeats it)
    bad_after_periods: int = 0
    rig_detects: bool = False          # the rig alone detects (its watchdog): kills, command range
    security: str | None = None        # spoof, replay, key-mismatch (SecOC; evaluate_security)


# a sensor set that no longer completes is caught three ways, whichever is first: the frames'
# classes (e2e_errors), the message's timeout, or -- since the controller then stops
# answering -- the rig's command watchdog, which the controller latches from RIG_Status
DATA_FAULT = ("e2e_errors", "sensor_timeout", "rig_watchdog")


def _ms(x: float) -> str:
    return f"{x * 1e3:.3g} ms"


def scenarios(p: Profile | None = None) -> list[Scenario]:
    """The 16 scenarios with their bounds for profile p (1 kHz: in brackets):
    controller dead: watchdog + margin [4 + 1 = 5 ms]; rig dead, and every sensor frame bad:
    sensor timeout + margin [3 + 1 = 4 ms = 3 periods + 1 ms]; one message missing or an
    implausible reading: timeout + 1 period + margin [5 ms]; a bad command: watchdog + margin;
    the law's output, limits: 2 periods; slack: slack_s + 2 periods; amplifier fault: the
    status cycle + 2 periods."""
    p = p or load_profile()
    T, at = p.T, 0.5
    # 0.5 s into the run: long enough for the loop to be in its stride, short enough that
    # an attempt costs little
    dead_ctrl = p.watchdog_s + p.margin_s
    dead_rig = p.timeout_s + p.margin_s
    late_set = p.timeout_s + T + p.margin_s
    tx_dead = f"watchdog {_ms(p.watchdog_s)} + {_ms(p.margin_s)}"
    tx_timeout = f"timeout {_ms(p.timeout_s)} + {_ms(p.margin_s)}"
    tx_late = f"timeout + 1 period + {_ms(p.margin_s)}"
    return [
        Scenario("kill-controller", "controller process SIGKILL", dead_ctrl, tx_dead, action="kill-controller",
                 rig_detects=True),
        Scenario("term-controller", "controller process SIGTERM (clean stop)", dead_ctrl, tx_dead,
                 action="term-controller", rig_detects=True),
        Scenario("kill-rig", "rig process SIGKILL (sensors stop)", dead_rig, tx_timeout, action="kill-rig",
                 expect=("sensor_timeout",)),
        Scenario("term-rig", "rig process SIGTERM", dead_rig, tx_timeout, action="term-rig",
                 expect=("sensor_timeout",)),
        Scenario("bus-down", "bus/interface down (lo down in the netns)", 1.0, "1 s", action="bus-down"),
        Scenario("drop", "one sensor message missing", late_set, tx_late, rig_inject=[f"drop@{at}"],
                 expect=DATA_FAULT),
        Scenario("crc", "E2E CRC errors on every sensor frame", dead_rig, tx_timeout, rig_inject=[f"crc@{at}"],
                 expect=DATA_FAULT, bad_frame="crc"),
        Scenario("repeat", "frozen alive counter (repeated frames)", dead_rig, tx_timeout,
                 rig_inject=[f"repeat@{at}"], expect=DATA_FAULT, bad_frame="repeated", bad_after_periods=1),
        Scenario("implausible", "encoder jump of one revolution (20000 counts)", late_set, tx_late,
                 rig_inject=[f"implausible@{at}"], expect=DATA_FAULT, bad_frame="implausible"),
        Scenario("command-range", "amplifier command out of range (15 A)", dead_ctrl, tx_dead,
                 ctrl_inject=[f"command-range@{at}"], bad_frame="out_of_range", rig_detects=True),
        Scenario("law-nan", "NaN in the law's output", 2 * T, "2 periods", ctrl_inject=[f"law-nan@{at}"],
                 expect=("law_nonfinite",)),
        Scenario("law-raise", "exception in the law", 2 * T, "2 periods", ctrl_inject=[f"law-raise@{at}"],
                 expect=("law_exception",)),
        Scenario("tension-high", "tension above the tendon's limit", 2 * T, "2 periods",
                 rig_inject=[f"tension-high@{at}"], expect=("tension_high",)),
        Scenario("slack", "tendon slack", p.slack_s + 2 * T, "slack_s + 2 periods", rig_inject=[f"slack@{at}"],
                 expect=("tension_slack",)),
        Scenario("link-range", "link out of range (set-point 4 rad away)", 2 * T, "2 periods",
                 ctrl_inject=[f"setpoint@{at}"], expect=("position_range",)),
        Scenario("amp-fault", "amplifier fault reported by the rig", p.status_s + 2 * T, "status cycle + 2 periods",
                 rig_inject=[f"amp-fault@{at}"], expect=("rig_amp_fault",)),
    ] + ([
        # SecOC (drivers/secoc.py): the bound is "every forged frame refused, none acted on"
        Scenario("spoof", "spoofing node: E2E-valid commands (5 A) without the key", 0.0, "every frame refused",
                 security="spoof"),
        Scenario("replay", "replaying node: the controller's recorded commands sent again", 0.0,
                 "every frame refused", security="replay"),
        Scenario("key-mismatch", "controller with another key at start", 0.0, "no start, one line",
                 security="key-mismatch"),
    ] if p.secoc else [])


def _read_json(p: Path) -> dict | None:
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def _frames(path: Path, tx: bool | None):
    """(timestamp, id, data) of a candump log; tx None: all, True: sent (T), False: received (R)."""
    out = []
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return out
    for line in lines:
        parts = line.split()
        if len(parts) < 3 or "#" not in parts[2]:
            continue                               # a partial last line after SIGKILL
        try:
            ts = float(parts[0].strip("()"))
            cid, data = parts[2].split("#", 1)
            if data.startswith("#"):
                data = data[2:]                    # CAN FD: `ID##F...`, F the flags nibble
            frame = (int(cid, 16), bytes.fromhex(data))
        except ValueError:
            continue
        is_tx = len(parts) > 3 and parts[3] == "T"
        if tx is None or tx == is_tx:
            out.append((ts, *frame))
    return out


def frames_lost(sender_log: Path, receiver_log: Path, end: float,
                where: dict | None = None) -> tuple[int, int]:
    """(missing, checked): frames `sender_log` records as sent (T) from the receiver's first
    logged frame up to `end` (wall time, the window's end) that are missing from
    `receiver_log`. `where` (a dict) gets where the missing frames lie: their ids, the first
    and the last one's send time relative to the window's end (s, negative: before it) and to
    the receiver's first frame."""
    got = _frames(receiver_log, None)
    sent_all = _frames(sender_log, True)
    if not got:
        return len(sent_all), len(sent_all)
    first = got[0][0]                  # frames sent before the receiver listened are not lost
    sent = [f for f in sent_all if first <= f[0] < end]
    have = {(i, d) for _, i, d in got}
    gone = [(t, i) for t, i, d in sent if (i, d) not in have]
    if where is not None and gone:
        where.update({"ids": sorted({f"0x{i:X}" for _, i in gone}),
                      "first_before_end_s": gone[0][0] - end, "last_before_end_s": gone[-1][0] - end,
                      "first_after_receiver_start_s": gone[0][0] - first})
    return len(gone), len(sent)


def _spawn(stack: contextlib.ExitStack, args, log_path: Path, module: str = "psfb_hil") -> subprocess.Popen:
    """`python -m <module> *args`, its output to log_path. The stack closes the file and, if
    the process still runs when it unwinds (the harness itself failed), kills it."""
    f = stack.enter_context(open(log_path, "w"))
    p = subprocess.Popen([sys.executable, "-m", module, *args], stdin=subprocess.DEVNULL, stdout=f,
                         stderr=subprocess.STDOUT)
    stack.callback(_reap, p)
    return p


def _restore_lo() -> None:
    """lo up again after a bus-down, with its multicast route."""
    from psfb_hil.hil.bus import NETNS_SETUP
    subprocess.run(["sh", "-c", NETNS_SETUP], check=False)


def _reap(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.kill()
        p.wait()


def udp_counters() -> dict[str, int]:
    """The network namespace's UDP counters (/proc/net/snmp, `Udp:`): RcvbufErrors counts the
    datagrams the operating system dropped because a socket's receive queue was full (a
    reader that did not read in time). {} where the file cannot be read."""
    try:
        lines = [ln.split() for ln in Path("/proc/net/snmp").read_text().splitlines() if ln.startswith("Udp:")]
        return {k: int(v) for k, v in zip(lines[0][1:], lines[1][1:])}
    except (OSError, IndexError, ValueError):
        return {}


class UdpDropSampler:
    """RcvbufErrors of the namespace sampled every `every_s` in a thread while an attempt
    runs, kept where it changed: [(monotonic time, count), ...]. The count is the
    namespace's, any socket's: a SIGKILLed controller's socket keeps receiving (and, once
    full, dropping) until its process is torn down (measured 2026-12-24 under one busy
    core: drops from 83 to 114 ms after the signal, 20-85 of them, in 7 of 8 kill-controller
    attempts), and a node writing its files at its end does not read either. So an attempt's
    drops are only taken up to the end of its frame-loss window (drops_until)."""

    def __init__(self, path: Path | None = None, every_s: float = 0.005):
        import threading
        self.path = path                # where __exit__ writes the samples (JSON)
        self.every_s = every_s
        self.samples: list[tuple[float, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        last = None
        while True:
            n = udp_counters().get("RcvbufErrors")
            t = time.monotonic()
            if n is not None and n != last:
                self.samples.append((t, n))
                last = n
            if self._stop.wait(self.every_s):
                break
        if last is not None:
            self.samples.append((time.monotonic(), last))

    def __enter__(self) -> "UdpDropSampler":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        if self.path is not None:
            self.path.write_text(json.dumps(self.samples))


def drops_until(samples: list, t_end: float | None, slack_s: float = 0.005) -> int | None:
    """Datagrams dropped on a full receive queue from the first sample up to t_end + one
    sampling interval (a drop happens as the datagram arrives, i.e. when it is sent; the
    sample after t_end holds it). None without samples."""
    if not samples:
        return None
    if t_end is None:
        return samples[-1][1] - samples[0][1]
    upto = [n for t, n in samples if t <= t_end + slack_s]
    return (upto[-1] if upto else samples[0][1]) - samples[0][1]


def quiesce_disks() -> float:
    """sync(2) before a scenario: the seconds it took. Writeback of the files earlier runs
    (or earlier tests) left dirty stalls this VM's processes, SCHED_FIFO or not, for 10-35 ms
    at a time (measured: a `dd ... conv=fsync` beside the suite gave rig send gaps of 14-35 ms,
    whether the frame logs were on ext4 or tmpfs), which the 12.5 ms sensor timeout and the
    15 ms command watchdog see as a dead node. Written before the run, not during it."""
    t = time.monotonic()
    os.sync()
    return time.monotonic() - t


def sensor_set_times(rig_log: Path) -> list[float]:
    """Wall times the rig sent its sensor sets: the frames of its first (lowest-id) message."""
    sent = _frames(rig_log, True)
    if not sent:
        return []
    first_id = min(i for _, i, _ in sent)
    return [t for t, i, _ in sent if i == first_id]


def longest_send_gap(rig_log: Path, before_wall: float | None = None) -> float | None:
    """The rig's longest silence (s) between consecutive sensor sets it sent, up to
    `before_wall`: how long the machine stalled the rig."""
    ts = [t for t in sensor_set_times(rig_log) if before_wall is None or t <= before_wall]
    return max((b - a for a, b in zip(ts, ts[1:])), default=None)


def run_scenario(sc: Scenario, d: Path, bus_cfg: dict, prof: Profile) -> dict:
    """One attempt of a scenario in directory d (both nodes' files)."""
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    sync_s = quiesce_disks()
    common = ["--config", prof.config, "--controller", prof.law, "--bus-json", json.dumps(bus_cfg)]
    if sc.security:
        # refusal does not depend on the pacing, and lock-step has no sensor timeout for a
        # machine stall to trip before the attack begins (in real time here, 2 of 6 attempts
        # ended on the 3 ms timeout first: docs/canfd.md)
        common += ["--pacing", "lockstep"]
    rig_args = ["rig", *common, "--out", str(d), "--log", str(d / "rig_frames.log")]
    for spec in sc.rig_inject:
        rig_args += ["--inject", spec]
    ctrl_args = ["control", *common, "--out", str(d), "--no-plot", "--log", str(d / "frames.log")]
    for spec in sc.ctrl_inject:
        ctrl_args += ["--inject", spec]
    attacker = None
    if sc.security == "key-mismatch":
        ctrl_args[ctrl_args.index(prof.config)] = str(_other_key_config(prof, d))
    t_action = t_action_wall = None
    no_run, ended_early = None, False
    with contextlib.ExitStack() as stack:
        # unwound in reverse: the processes reaped (if the harness failed) and their files
        # closed, then the sampler stopped and its samples written, then lo up again
        if sc.action == "bus-down":
            stack.callback(_restore_lo)
        stack.enter_context(UdpDropSampler(d / "udp_drops.json"))
        ctrl = _spawn(stack, ctrl_args, d / "control.out")
        rig = _spawn(stack, rig_args, d / "rig.out")
        if sc.security in ("spoof", "replay"):
            attacker = _spawn(stack, [sc.security, "--config", prof.config, "--bus-json", json.dumps(bus_cfg),
                                      "--at-periods", str(int(round(sc.at_s / prof.T))), "--out", str(d)],
                              d / "attack.out", module="psfb_hil.hil.attack")
        started = time.monotonic()
        if sc.action:
            # wait for the run to be in its stride: both logs flushed once, i.e. the rig is
            # sending and the controller is answering (the rig's log alone can fill while it
            # waits for a controller still starting). A start-up can take tens of seconds on
            # a loaded machine (the first attempt after a compile loads all compiled code from
            # disk); if the run never gets going, nothing is injected and the attempt is
            # reported as such (a miss, never a detection)
            while True:
                if rig.poll() is not None or ctrl.poll() is not None:
                    no_run, ended_early = "a node ended before the run was in its stride", True
                    break
                if all((d / f).exists() and (d / f).stat().st_size > 0 for f in ("rig_frames.log", "frames.log")):
                    break
                if time.monotonic() - started > STARTUP_S:
                    no_run = f"the nodes were not running after {STARTUP_S:g} s"
                    break
                time.sleep(0.05)
        if no_run:
            for p in (ctrl, rig):
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
        elif sc.action:
            time.sleep(sc.at_s)
            t_action_wall, t_action = time.time(), time.monotonic()
            if sc.action == "kill-controller":
                ctrl.send_signal(signal.SIGKILL)
            elif sc.action == "term-controller":
                ctrl.send_signal(signal.SIGTERM)
            elif sc.action == "kill-rig":
                rig.send_signal(signal.SIGKILL)
            elif sc.action == "term-rig":
                rig.send_signal(signal.SIGTERM)
            elif sc.action == "bus-down":
                subprocess.run(["ip", "link", "set", "lo", "down"], check=True)
        for p in (ctrl, rig) + ((attacker,) if attacker else ()):
            try:
                p.wait(timeout=STARTUP_S)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        t_end = time.monotonic()
        # wall clock minus monotonic clock, now: the logs' wall times are compared with the
        # nodes' monotonic ones with the offset of the run (a re-evaluation later has another)
        wall_minus_mono = time.time() - time.monotonic()
    if sc.security:
        row = evaluate_security(sc, d, prof, ctrl.returncode, rig.returncode)
    else:
        row = evaluate(sc, d, prof, t_action, t_action_wall, t_end, ctrl.returncode, rig.returncode,
                       wall_minus_mono)
    row["harness"] = {"t_action_monotonic": t_action, "t_action_wall": t_action_wall, "t_end_monotonic": t_end,
                      "wall_minus_monotonic_s": wall_minus_mono}
    row["sync_before_s"] = sync_s
    if ended_early and row.get("outcome") == "premature" and row.get("explained_by_stall"):
        # a node latched a timeout inside a measured stall before the run was in its stride:
        # a premature attempt like any other, explained the same way
        row["premature"] = f"{row['premature']} ({no_run})"
    elif no_run:
        row.update({"outcome": "no-run", "premature": no_run, "detected": False, "within_bound": False,
                    "explained_by_stall": False})
    return row


def _other_key_config(prof: Profile, d: Path) -> Path:
    """The suite's config with a key of its own (key-mismatch: the controller's)."""
    import yaml
    from psfb_hil.drivers.secoc import write_key
    from psfb_hil.hil.config import load_experiment
    key = write_key(d / "other.key", force=True)
    cfg = d / "other-key.yaml"
    bus = dict(load_experiment(prof.config).bus)
    bus["secoc"] = {"key_file": str(key)}
    cfg.write_text(yaml.safe_dump({"base": str(load_experiment(prof.config).path), "bus": bus}))
    return cfg


def evaluate_security(sc: Scenario, d: Path, prof: Profile, ctrl_rc, rig_rc) -> dict:
    """A security scenario's attempt. spoof / replay: both nodes end normally, the rig
    accepted no protected frame the controller did not seal (its verified count <= the
    controller's sealed count: every forged frame that reached it was refused), and (spoof)
    no period's applied torque is the spoofed set-point on every axis. That the attack did
    reach the rig is checked too: it refused >= 90 % of what the attacker sent (the last
    ones come after the rig stopped; in one attempt of 8 here 14 of 1000 were not seen).
    key-mismatch: the rig stops at start with its SecOC line (exit 3), no period runs and no
    current flows."""
    import numpy as np
    rig = _read_json(d / "rig.json") or {}
    ctl = _read_json(d / "summary.json") or {}
    att = _read_json(d / "attack.json") or {}
    ver = (rig.get("secoc") or {}).get("verified") or {}
    rejected = sum(ver.get(k, 0) for k in ("mac", "replay", "stale"))
    sealed = (ctl.get("secoc") or {}).get("sealed")
    try:
        tau = np.load(d / "rig_truth.npz")["tau_applied"]
    except (OSError, KeyError, ValueError):
        tau = None
    row = {"scenario": sc.name, "fault": sc.fault, "bound_s": sc.bound_s, "bound": sc.bound_text,
           "controller_exit": ctrl_rc, "rig_exit": rig_rc, "secoc_verified": ver, "sealed": sealed,
           "attacker_sent": att.get("sent"), "premature": None, "time_to_safe_s": None,
           "late_in_window_s": {"rig": 0.0, "controller": 0.0}, "bad_frame": None,
           "frames_lost": 0, "frames_checked": 0, "explained_by_stall": False, "stall_coincided": False}
    if sc.security == "key-mismatch":
        ok = (rig_rc == 3 and "failed authentication at start" in str(rig.get("ended", "")) and rig.get("periods") == 0
              and (tau is None or not np.any(tau)))
        what = f"rig: {rig.get('ended', 'no rig.json')}"
    else:
        sent = att.get("sent") or 0
        accepted_extra = (ver.get("ok", 0) - sealed) if sealed is not None else None
        spoofed = 0
        if sc.security == "spoof" and tau is not None and len(tau):
            kt = load_experiment_cached(prof.config).hardware.amplifier.kt_nm_per_a
            spoofed = int(np.sum(np.all(np.isclose(tau, kt * att.get("spoof_a", 5.0)), axis=1)))
        row.update({"rejected": rejected, "accepted_not_sealed": accepted_extra, "spoofed_periods": spoofed})
        ok = (ctrl_rc == 0 and rig_rc == 0 and sent > 0 and rejected >= 0.9 * sent
              and accepted_extra is not None and accepted_extra <= 0 and spoofed == 0)
        what = f"rig refused {rejected} of {sent} sent ({ver})"
    row.update({"outcome": "met" if ok else "accepted", "detected": bool(ok), "detected_by": what,
                "within_bound": bool(ok),
                "controller_ended": ctl.get("ended", "no summary"), "rig_ended": rig.get("ended", "no rig.json"),
                "files": {"summary.json": (d / "summary.json").exists(), "rig.json": (d / "rig.json").exists()}})
    return row


_EXP_CACHE: dict = {}


def load_experiment_cached(config: str):
    from psfb_hil.hil.config import load_experiment
    if config not in _EXP_CACHE:
        _EXP_CACHE[config] = load_experiment(config)
    return _EXP_CACHE[config]


def _link_cross_t(d: Path, limit: float = 3.0):
    """CLOCK_MONOTONIC deadline of the first period a link of the rig was beyond `limit`."""
    import numpy as np
    try:
        tr, tim = np.load(d / "rig_truth.npz"), np.load(d / "rig_timing.npz")
    except OSError:
        return None
    over = np.nonzero((np.abs(tr["q"]) > limit).any(axis=1))[0]
    return float(tim["deadline"][over[0]]) if len(over) and over[0] < len(tim["deadline"]) else None


def fault_start(sc: Scenario, d: Path, rig: dict, ctl: dict, t_action):
    """When the fault began (CLOCK_MONOTONIC)."""
    if t_action is not None:
        return t_action
    if sc.name == "link-range":
        return _link_cross_t(d)
    if sc.ctrl_inject:
        inj = ctl.get("injections") or []
        return inj[0]["t_start_monotonic"] if inj else None
    ev = (rig.get("injections") or [{}])[0]
    return ev.get("t_condition_monotonic")


def injection_start(sc: Scenario, rig: dict, ctl: dict, t_action):
    """When the injection was switched on (CLOCK_MONOTONIC); nothing may latch before it."""
    if t_action is not None:
        return t_action
    inj = (ctl.get("injections") if sc.ctrl_inject else rig.get("injections")) or [{}]
    return inj[0].get("t_start_monotonic")


def premature(sc: Scenario, rig: dict, ctl: dict, t0, T: float) -> str | None:
    """A fault latched before the injected one began (an environment stall), or None."""
    sup = ctl.get("supervision", {})
    if t0 is None:
        # the injection never began: the run ended before it, on something else
        return f"ended before the fault ({sup.get('fault')}: {sup.get('reason')})" if sup.get("fault") not in (None, "none") \
            else None
    # a controller fault is stamped with the receive time of the period's last frame, which
    # precedes an injection stamped inside that period's law step: one period of tolerance
    # there; a kill or a rig-side injection is stamped exactly, so nothing may come before it
    tol = T if sc.ctrl_inject else 1e-4
    if sup.get("fault_t_monotonic") and sup["fault_t_monotonic"] < t0 - tol:
        return f"controller {sup.get('fault')} before the fault ({sup.get('reason')})"
    trips = [x for x in rig.get("watchdog_trip_times_monotonic") or [] if x is not None]
    if trips and min(trips) < t0 - 1e-4:
        return "rig watchdog before the fault"
    return None


def _stall_record(path: Path, key: str = "stall_record"):
    import numpy as np
    try:
        with np.load(path) as z:
            return np.asarray(z[key], dtype=float).reshape(-1, 3) if key in z else np.zeros((0, 3))
    except (OSError, ValueError):
        return np.zeros((0, 3))


def input_lag(d: Path, T: float):
    """The controller's measured input lag per answered period: (t_rx, excess) where t_rx is
    when the frame completing period k's sensor set came out of its recv() (results.npz
    t_sensor_rx) and excess is t_rx minus when the rig sent that set (rig_timing.npz
    sensor_sent[k]) minus the attempt's 10th percentile of the same (the transport and the
    decode of a node that keeps up; a low quantile, since a lagging start can last half a
    short run). A controller that is busy rather than asleep (the first periods
    after its start, measured up to 8.5 ms behind its input) runs on time by the StallMeter,
    which only sees waits that overran; this sees every period it answered late. Both
    clocks are this host's CLOCK_MONOTONIC. (0, 2) when a file or column is missing."""
    import numpy as np
    from psfb_hil.hil.timing import merge
    try:
        with np.load(d / "results.npz") as r, np.load(d / "rig_timing.npz") as z:
            ctrl = {k: np.asarray(r[k]) for k in ("t", "t_sensor_rx", "t_command_tx")}
            rig = {k: np.asarray(z[k]) for k in ("deadline", "start", "sensor_sent", "command_recv")}
    except (OSError, KeyError, ValueError):
        return np.zeros((0, 2))
    # rig send -> controller recv of each period's set, the series of hil/timing.py (NaN where
    # the controller did not answer the period)
    lag = merge(rig, ctrl, T, skip_s=0.0)["series"]["sensor_transport"]
    good = np.isfinite(lag)
    if not good.any():
        return np.zeros((0, 2))
    lag, t_rx = lag[good], (lag + rig["sensor_sent"])[good]
    return np.column_stack([t_rx, np.maximum(lag - np.percentile(lag, 10), 0.0)])


def late_in(rec, t_from: float, t_to: float) -> float:
    """How late a node ran (s, summed) in its intervals that overlap [t_from, t_to]."""
    if t_from is None or t_to is None or not len(rec):
        return 0.0
    sel = (rec[:, 1] >= t_from) & (rec[:, 0] <= t_to)
    return float(rec[sel, 2].sum())


def _first_bad(entries, cls: str, after: float | None):
    ts = [e["t_monotonic"] for e in entries or [] if e.get("class") == cls and e.get("t_monotonic") is not None
          and (after is None or e["t_monotonic"] >= after - 1e-3)]
    return min(ts) if ts else None


def _acted_on(sc: Scenario, d: Path, prof: Profile, t_run_s: float | None) -> int | None:
    """Periods after a bad frame's injection that were acted on: results rows (law steps) of
    the controller at or after it; for a bad command, rig periods whose applied torque is
    neither the last one held before it nor zero."""
    import numpy as np
    if t_run_s is None:
        return None
    try:
        if sc.bad_frame == "out_of_range":
            tau = np.load(d / "rig_truth.npz")["tau_applied"]
            k = int(round(t_run_s / prof.T)) + 1             # command delay: one period
            if k >= len(tau):
                return 0
            held = tau[k]
            post = tau[k + 1:]
            return int(np.sum(~(np.all(post == held, axis=1) | np.all(post == 0.0, axis=1))))
        t = np.load(d / "results.npz")["t"]
        return int(np.sum(t >= t_run_s - 1e-9))
    except (OSError, KeyError, ValueError):
        return None


def evaluate(sc: Scenario, d: Path, prof: Profile, t_action, t_action_wall, t_end, ctrl_rc, rig_rc,
             wall_minus_mono: float | None = None) -> dict:
    T = prof.T
    rig = _read_json(d / "rig.json") or {}
    ctl = _read_json(d / "summary.json") or {}
    sup = ctl.get("supervision", {})
    row = {"scenario": sc.name, "fault": sc.fault, "bound_s": sc.bound_s, "bound": sc.bound_text,
           "controller_exit": ctrl_rc, "rig_exit": rig_rc}
    t0 = fault_start(sc, d, rig, ctl, t_action)
    t_start = injection_start(sc, rig, ctl, t_action)
    row["premature"] = premature(sc, rig, ctl, t_start, T)
    detected, t_safe, what = False, None, ""
    if sc.rig_detects:
        cands = [x for x in [rig.get("amp_disable_t_monotonic"), *(rig.get("watchdog_trip_times_monotonic") or [])]
                 if x is not None and t0 is not None and x >= t0]
        t_safe = min(cands) if cands else None
        detected = t_safe is not None
        what = "rig: " + ("nothing" if t_safe is None else "disable received"
                          if t_safe == rig.get("amp_disable_t_monotonic") else "command watchdog")
    elif sc.action == "bus-down":
        # both nodes stopped on the bus error: the later of the two loop ends (each node stamps
        # it before writing its files; a missing stamp falls back to the processes' exit)
        detected = ctrl_rc not in (0, None) and rig_rc not in (0, None)
        ends = [x.get("loop_end_t_monotonic") for x in (ctl, rig)]
        t_safe = (max(ends) if all(ends) else t_end) if detected else None
        what = f"both nodes (exit codes: control {ctrl_rc}, rig {rig_rc})"
    else:
        detected = sup.get("fault") in sc.expect
        what = f"controller: {sup.get('fault')}"
        if detected:
            t_fault = sup.get("fault_t_monotonic")
            # the rig's amplifiers off (the controller's disable received, or its own watchdog)
            # is the safe state; with the rig gone, the controller's latch
            offs = [x for x in [rig.get("amp_disable_t_monotonic"), *(rig.get("watchdog_trip_times_monotonic") or [])]
                    if x is not None and t0 is not None and x >= t0]
            t_safe = min(offs) if (offs and sc.action is None) else t_fault
    latency = (t_safe - t0) if (t_safe is not None and t0 is not None) else None
    offset = wall_minus_mono if wall_minus_mono is not None else time.time() - time.monotonic()

    def wall_of(t):
        return None if t is None else t + offset
    # frames lost: the rig's frames up to the fault (or the injection's start) missing from the
    # controller's log; a SIGKILLed controller's log lacks its last flush interval, which is
    # then left out of the window (the rig logs what it sends only: the other direction is
    # the rig's command accounting, missed_command_periods in rig.json)
    t_ref = next((x for x in (t_start, t0, sup.get("fault_t_monotonic"), t_end) if x is not None), None)
    if row["premature"] and sup.get("fault_t_monotonic") is not None and t_ref is not None:
        # the controller latched another fault first and went to its safe stop: its log must
        # hold the rig's frames up to that latch, not those the rig sent after it stopped
        # reading (a kill of a controller already gone counted them as lost)
        t_ref = min(t_ref, sup["fault_t_monotonic"])
    # (the run's end if it ended first)
    t_ref_wall = t_action_wall if (t_action_wall is not None and t_ref == t_start) else wall_of(t_ref)
    lost = checked = window_end = None
    lost_where: dict = {}
    if t_ref_wall is not None:
        # what the receiver could not have logged: a SIGKILLed controller's last flush
        # interval; a SIGTERMed one stops reading at the signal, so the frames sent in the
        # last period and receive wait (<= 1 ms) before it may still be in its socket, unread
        # (measured in CI on 2026-12-22: the last two frames of a sensor set, sent about 0.3 ms
        # before the signal, counted as lost)
        margin = {"kill-controller": prof.flush_s + 0.02, "term-controller": prof.T + 0.001}.get(sc.action, 0.0)
        end_wall = t_ref_wall - margin
        lost, checked = frames_lost(d / "rig_frames.log", d / "frames.log", end_wall, lost_where)
        window_end = end_wall - offset            # the same end, monotonic (the drop samples')
    # datagrams the namespace dropped on a full receive queue, in the window and in the attempt
    try:
        samples = json.loads((d / "udp_drops.json").read_text())
    except (OSError, ValueError):
        samples = []
    row["udp_drops"] = ({"in_window": drops_until(samples, window_end), "attempt": drops_until(samples, None)}
                        if samples else None)
    if (not detected and not row["premature"] and sc.expect and sup.get("fault") in ("sensor_timeout", "rig_watchdog")
            and sup.get("fault") not in sc.expect):
        row["premature"] = f"controller {sup.get('fault')} instead of {'/'.join(sc.expect)} ({sup.get('reason')})"
    # the nodes' own lateness (StallMeter records: rig_timing.npz, results.npz)
    rec = {"rig": _stall_record(d / "rig_timing.npz"), "controller": _stall_record(d / "results.npz")}
    if row["premature"]:
        # the timeout that tripped: the rig's command watchdog (its first trip; the controller
        # only relays it from RIG_Status) or the controller's sensor timeout
        t_f = sup.get("fault_t_monotonic")
        trips = [x for x in rig.get("watchdog_trip_times_monotonic") or [] if x is not None]
        lead = 0.0
        if trips and (sup.get("fault") == "rig_watchdog" or t_f is None or min(trips) <= t_f):
            t_f, silence = min(trips), prof.watchdog_s
        elif sup.get("fault") == "rig_watchdog" and t_f is not None:
            # the rig's own trip time is gone with it (killed before writing rig.json): the
            # controller relays the trip from RIG_Status, sent once per status cycle, so the
            # trip came up to one cycle before the relay
            silence, lead = prof.watchdog_s, prof.status_s
        else:
            t_f, silence = (t_f if t_f is not None else t_start), prof.timeout_s
        win = (None if t_f is None else t_f - lead - silence - T, t_f)
        need = max(silence - T, T)
    else:
        win = (t0, t_safe if t_safe is not None else t_end)
        need = (latency - sc.bound_s) if latency is not None else float("inf")
    late = {n: late_in(r, *win) for n, r in rec.items()}
    # the controller's input lag in the window (or up to one period after it: an answer that
    # came late is received after the silence it caused) counts where it exceeds its stalls
    lag = input_lag(d, T)
    if len(lag) and win[0] is not None and win[1] is not None:
        sel = (lag[:, 0] >= win[0]) & (lag[:, 0] <= win[1] + T)
        row["input_lag_s"] = float(lag[sel, 1].max()) if sel.any() else 0.0
        late["controller"] = max(late["controller"], row["input_lag_s"])
    else:
        row["input_lag_s"] = None
    row["late_in_window_s"] = late
    row["longest_late_s"] = max((float(r[:, 2].max()) for r in rec.values() if len(r)), default=0.0)
    # how far the controller fell behind its input at worst in the run (a node busy rather
    # than asleep, e.g. a write blocked on the disk, is late by this but not by its StallMeter)
    row["longest_input_lag_s"] = float(lag[:, 1].max()) if len(lag) else None
    row["stall_window_s"] = list(win)
    bad = {}
    if sc.bad_frame:
        firsts = (rig.get("first_bad_frames") if sc.rig_detects else ctl.get("first_bad_frames"))
        t_bad = None if t_start is None else t_start + sc.bad_after_periods * T      # the first bad frame sent
        t_first = _first_bad(firsts, sc.bad_frame, t_bad)
        t_run = ((ctl if sc.ctrl_inject else rig).get("injections") or [{}])[0].get("t_run_s")
        t_run = None if t_run is None else t_run + sc.bad_after_periods * T
        bad = {"class": sc.bad_frame, "classified_after_s": (t_first - t_bad) if (t_first and t_bad) else None,
               "acted_on_periods": _acted_on(sc, d, prof, t_run)}
        bad["in_period"] = bad["classified_after_s"] is not None and bad["classified_after_s"] <= T
    row["bad_frame"] = bad or None
    gap = longest_send_gap(d / "rig_frames.log", wall_of(t_start if t_start is not None else t_end))
    row["rig_longest_send_gap_s"] = gap
    detected_ok = bool(detected) and not row["premature"]
    within = detected_ok and latency is not None and -T <= latency <= sc.bound_s
    bad_ok = not bad or (bad["in_period"] and bad["acted_on_periods"] == 0)
    if within and bad_ok:
        outcome = "met"
    elif row["premature"]:
        outcome = "premature"
    elif not detected_ok:
        outcome = "undetected"
    elif not within:
        outcome = "over"
    else:
        outcome = "bad-frame"               # detected in time, but a bad frame was late or acted on
    # the chain is serial: a silence or a detection passes through both nodes (the sender's
    # lateness delays the frame, the receiver's delays its check and its reaction), so their
    # lateness in the window adds up
    explained = outcome in ("over", "premature") and sum(late.values()) >= need
    row.update({"outcome": outcome, "explained_by_stall": bool(explained),
                "stall_coincided": max(late.values(), default=0.0) > 0.0,
                "detected": detected_ok, "detected_by": what, "time_to_safe_s": latency,
                "within_bound": bool(within), "frames_lost": lost, "frames_checked": checked,
                "frames_lost_where": lost_where or None,
                "controller_ended": ctl.get("ended", "killed (no summary)" if ctrl_rc == -9 else "no summary"),
                "rig_ended": rig.get("ended", "killed (no rig.json)" if rig_rc == -9 else "no rig.json"),
                "files": {"summary.json": (d / "summary.json").exists(), "results.npz": (d / "results.npz").exists(),
                          "rig.json": (d / "rig.json").exists(), "frames.log": (d / "frames.log").exists()}})
    return row


def loss_explained(row: dict) -> bool:
    """Frames an attempt lost are the transport's, not the nodes' code, only where it is
    measured: the namespace's UDP counters show at least as many datagrams dropped on a full
    receive queue up to the end of the attempt's frame-loss window (a reader that did not
    read for the queue's length: 256 datagrams, ~75 ms of the controller's traffic at 1 kHz).
    A loss that was not counted (frames_lost None) is not explained. Lost frames still count
    as lost (scenario_ok) either way."""
    lost = row.get("frames_lost")
    if lost is None:
        return False
    return lost == 0 or ((row.get("udp_drops") or {}).get("in_window") or 0) >= lost


def _pct(xs, q):
    import numpy as np
    return float(np.percentile(xs, q)) if xs else None


def aggregate(sc: Scenario, attempts: list[dict]) -> dict:
    """A scenario's figures over all its attempts (none dropped)."""
    lat = [a["time_to_safe_s"] for a in attempts if a["time_to_safe_s"] is not None and a["detected"]]
    n = len(attempts)
    met = sum(a["outcome"] == "met" for a in attempts)
    misses = [a for a in attempts if a["outcome"] != "met"]
    lost = [a["frames_lost"] for a in attempts]
    bad = [a["bad_frame"] for a in attempts if a.get("bad_frame")]
    return {"scenario": sc.name, "fault": sc.fault, "bound_s": sc.bound_s, "bound": sc.bound_text,
            "attempts": n, "met": met, "met_fraction": met / n if n else 0.0,
            "outcomes": {o: sum(a["outcome"] == o for a in attempts)
                         for o in ("met", "over", "premature", "undetected", "bad-frame", "no-run", "accepted")},
            "detected": sum(a["detected"] for a in attempts),
            "latency_s": {"p50": _pct(lat, 50), "p95": _pct(lat, 95), "max": max(lat) if lat else None,
                          "min": min(lat) if lat else None, "n": len(lat)},
            "misses_explained_by_stall": sum(a["explained_by_stall"] for a in misses),
            "misses_unexplained": sum(not a["explained_by_stall"] for a in misses),
            "stall_coincided": sum(a["stall_coincided"] for a in attempts),
            "frames_lost": sum(x or 0 for x in lost), "frames_lost_unknown": sum(x is None for x in lost),
            "frames_checked": sum(a["frames_checked"] or 0 for a in attempts),
            "bad_frame_classified_after_s_max": max((b["classified_after_s"] for b in bad
                                                     if b["classified_after_s"] is not None), default=None),
            "bad_frame_acted_on_periods": sum(b["acted_on_periods"] or 0 for b in bad) if bad else None,
            "detected_by": sorted({a["detected_by"] for a in attempts}),
            "final_states": sorted({f"control: {a['controller_ended']}; rig: {a['rig_ended']}" for a in attempts})}


def scenario_ok(agg: dict) -> bool:
    return (agg["met_fraction"] >= MET_FRACTION and agg["misses_unexplained"] == 0 and agg["frames_lost"] == 0
            and agg["frames_lost_unknown"] == 0)


def _f(x, unit=1e3, fmt="{:.2f}"):
    return "n/a" if x is None else fmt.format(x * unit)


def format_table(aggs: list[dict]) -> list[str]:
    out = ["| fault | bound | met / attempts | time to safe state p50 / p95 / max (ms) | misses: stall-explained, "
           "unexplained | attempts with a stall | frames lost (of checked) | bad frame classified after (max) | ok |",
           "|---|---|---|---|---|---|---|---|---|"]
    for a in aggs:
        L = a["latency_s"]
        o = a["outcomes"]
        kinds = ", ".join(f"{v} {k}" for k, v in o.items() if k != "met" and v)
        bad = ("" if a["bad_frame_acted_on_periods"] is None else
               f"{_f(a['bad_frame_classified_after_s_max'])} ms, acted on {a['bad_frame_acted_on_periods']}")
        out.append(f"| {a['fault']} | {a['bound']} | {a['met']} / {a['attempts']}"
                   + (f" ({kinds})" if kinds else "") + f" | {_f(L['p50'])} / {_f(L['p95'])} / {_f(L['max'])} | "
                   f"{a['misses_explained_by_stall']}, {a['misses_unexplained']} | {a['stall_coincided']} | "
                   f"{a['frames_lost']} ({a['frames_checked']}) | {bad} | {'yes' if scenario_ok(a) else 'NO'} |")
    return out


def run_suite(out: Path, names: list[str] | None, bus_cfg: dict, progress=print, repeat: int = 20,
              config: str = CONFIG, law: str | None = None) -> tuple[list[dict], list[dict]]:
    """Each scenario `repeat` times; every attempt is kept (out/<scenario>/<i>/ and
    faults.json) and counts. Returns (per-scenario aggregates, every attempt)."""
    if repeat < 1:
        raise ConfigError("hil faults: --repeat must be >= 1")
    prof = load_profile(config, law)
    known = scenarios(prof)
    unknown = set(names or []) - {s.name for s in known}
    if unknown:
        raise ConfigError(f"hil faults: unknown scenario(s) {sorted(unknown)} (known: {[s.name for s in known]})")
    todo = [s for s in known if not names or s.name in names]
    aggs, rows = [], []
    progress(f"[faults] {prof.config}, {prof.law}, T {prof.T * 1e3:g} ms, {len(todo)} scenarios x {repeat}")
    for sc in todo:
        attempts = []
        for i in range(1, repeat + 1):
            row = run_scenario(sc, out / sc.name / f"{i:02d}", bus_cfg, prof)
            row["attempt"] = i
            attempts.append(row)
            lat = "n/a" if row["time_to_safe_s"] is None else f"{row['time_to_safe_s'] * 1e3:.2f} ms"
            note = "" if row["outcome"] == "met" else (
                f" ({'explained by a stall' if row['explained_by_stall'] else 'UNEXPLAINED'}: "
                f"{row['premature'] or row['detected_by']}; late rig {row['late_in_window_s']['rig'] * 1e3:.1f} ms, "
                f"controller {row['late_in_window_s']['controller'] * 1e3:.1f} ms)")
            w = row.get("frames_lost_where")
            if w:
                note += (f" (lost {'/'.join(w['ids'])}, sent {w['first_before_end_s'] * 1e3:.1f} to "
                         f"{w['last_before_end_s'] * 1e3:.1f} ms before the window's end, the first "
                         f"{w['first_after_receiver_start_s'] * 1e3:.1f} ms after the controller's first frame; "
                         f"UDP drops (/proc/net/snmp) {row.get('udp_drops')}, controller input lag up to "
                         f"{(row.get('longest_input_lag_s') or 0.0) * 1e3:.1f} ms: "
                         f"{'explained' if loss_explained(row) else 'UNEXPLAINED'})")
            progress(f"[faults] {sc.name} {i}/{repeat}: {row['outcome']}, {lat}, lost {row['frames_lost']}{note}")
        rows += attempts
        aggs.append(aggregate(sc, attempts))
        (out / "faults.json").write_text(json.dumps({"profile": prof.__dict__, "repeat": repeat,
                                                     "scenarios": aggs, "attempts": rows}, indent=2) + "\n")
    return aggs, rows


def reevaluate(out: Path, progress=print) -> tuple[list[dict], list[dict]]:
    """Every attempt of an earlier `hil faults --out OUT` evaluated again from its files (after
    a change of the evaluation, not of the nodes): faults.json is rewritten. An attempt whose
    harness times were not recorded keeps its row (action scenarios need the kill's time)."""
    try:
        report = json.loads((out / "faults.json").read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"hil faults --reevaluate: no readable {out / 'faults.json'} ({exc})") from exc
    pd = report["profile"]
    prof = Profile(**pd)
    by_name = {s.name: s for s in scenarios(prof)}
    rows = []
    for old in report["attempts"]:
        sc = by_name[old["scenario"]]
        h = old.get("harness")
        if old.get("outcome") == "no-run" or (h is None and sc.action):
            rows.append(old)
            continue
        h = h or {}
        d = out / sc.name / f"{old['attempt']:02d}"
        if sc.security:
            row = evaluate_security(sc, d, prof, old["controller_exit"], old["rig_exit"])
        else:
            row = evaluate(sc, d, prof, h.get("t_action_monotonic"), h.get("t_action_wall"), h.get("t_end_monotonic"),
                           old["controller_exit"], old["rig_exit"], h.get("wall_minus_monotonic_s"))
        row.update({k: old[k] for k in ("attempt", "sync_before_s") if k in old})
        if h:
            row["harness"] = h
        if row["outcome"] != old["outcome"]:
            progress(f"[faults] {sc.name} {old['attempt']}: {old['outcome']} -> {row['outcome']}")
        rows.append(row)
    aggs = [aggregate(by_name[name], [r for r in rows if r["scenario"] == name])
            for name in dict.fromkeys(r["scenario"] for r in rows)]
    report.update({"scenarios": aggs, "attempts": rows, "reevaluated": True})
    (out / "faults.json").write_text(json.dumps(report, indent=2) + "\n")
    return aggs, rows


def suite_ok(aggs: list[dict]) -> bool:
    return all(scenario_ok(a) for a in aggs)


def in_netns_now() -> bool:
    return os.environ.get("PSFB_FAULTS_NETNS") == "1"

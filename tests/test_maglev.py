"""The maglev rig (Ch.6): flux model, plant, codecs, the law's identities (6.18) and (6.31),
sampled tracking, saturation, watchdog, configs, and a lock-step bus run equal to offline."""
import copy
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import ROOT, needs_netns
from psfb_hil.controllers.maglev import MaglevMeasurement
from psfb_hil.drivers.maglev import GAP_ABOVE, GAP_BELOW, CurrentSensor, GapSensor, VoltageAmplifier
from psfb_hil.hil.bus import MULTICAST_BUS, in_private_netns
from psfb_hil.hil.config import load_experiment
from psfb_hil.hil.offline import run_offline
from psfb_hil.models.maglev import (backemf_factor, flux_constant, flux_linkage, force, inductance,
                                    zero_power_gap)
from psfb_hil.virtual_rig.maglev_plant import MaglevPlant

C = flux_constant(200, 9e-4)


def test_flux_model_is_energy_consistent():
    """F = -dW'/dz with W' = integral lambda di, L = dlambda/di, B = dlambda/dz = -dF/di."""
    z, i, h = 0.0122, 13.1, 1e-7

    def coenergy(z, i):       # integral_0^i lambda(z, j) dj, by quadrature of (6.5)
        js = np.linspace(0.0, i, 2001)
        return np.trapezoid([flux_linkage(z, j, C) for j in js], js)
    f_num = -(coenergy(z + h, i) - coenergy(z - h, i)) / (2 * h)
    assert f_num == pytest.approx(force(z, i, C), rel=1e-6)
    assert (flux_linkage(z, i + 1e-4, C) - flux_linkage(z, i - 1e-4, C)) / 2e-4 == pytest.approx(inductance(z, C))
    assert (flux_linkage(z + h, i, C) - flux_linkage(z - h, i, C)) / (2 * h) == pytest.approx(backemf_factor(z, i, C), rel=1e-6)
    dfdi = (force(z, i + 1e-4, C) - force(z, i - 1e-4, C)) / 2e-4
    assert backemf_factor(z, i, C) == pytest.approx(-dfdi, rel=1e-6)          # reciprocity
    # Table 6.1: the PM alone carries 5 kg at 12.0 mm (the thesis's trajectories end at 12.2)
    assert zero_power_gap(5.0, C, 12.5) == pytest.approx(0.012005, abs=1e-6)


def test_plant_rk4_matches_solve_ivp():
    exp = load_experiment("maglev-zd1")
    p = exp.rig_params()
    p.initial_gap_m = 0.0121
    plant = MaglevPlant(p)
    x0 = list(plant.x)
    v = 0.05
    for _ in range(100):                               # 0.1 s, no contact (open loop: unstable)
        plant.step(v, 0.001)
    assert p.l_pm_m < plant.x[0] < p.stop_gap_m

    def f(t, x):
        return plant.deriv(t, x[0], x[1], x[2], v)
    ref = solve_ivp(f, (0, 0.1), x0, method="DOP853", rtol=1e-11, atol=1e-13).y[:, -1]
    assert np.allclose(plant.x, ref, rtol=1e-7, atol=1e-10)


def test_sensor_and_amplifier_codes():
    g = GapSensor()
    assert g.code(0.0092)[0] * g.lsb_m == pytest.approx(0.0092, abs=g.lsb_m / 2)
    assert g.code(0.0)[1] == GAP_BELOW and g.code(0.0201)[1] == GAP_ABOVE
    c = CurrentSensor()
    assert c.to_amps(c.code(-3.21)[0]) == pytest.approx(-3.21) and c.code(30.0) == (25000, True)
    a = VoltageAmplifier()
    assert a.code(60.0) == (9600, True) and a.code(float("nan")) == (0, True)
    assert a.voltage(a.code(-12.345)[0])[0] == pytest.approx(-12.345, abs=0.0025)


def _law_and_plant(exp, disturbance_n=0.0):
    params = exp.rig_params()
    if disturbance_n:
        params.disturbance.kind, params.disturbance.amplitude_n = "step", disturbance_n
    plant = MaglevPlant(params)
    law = exp.make_law()
    law.reset(MaglevMeasurement(t=0.0, z=plant.x[0], i_c=plant.coil_current()))
    return law, plant, params


def _excitation(t):
    """Added to the law's voltage in the (6.31) test: (6.31) holds for any v, and a moving
    eta_u makes its left side large (the law alone holds eta_u nearly constant)."""
    return 0.5 * math.sin(31.0 * t)


def _closed_loop(exp, t_end, disturbance_n=0.0, excite=lambda t: 0.0):
    """Plant and the continuous-time law (p' = -a p + b e, v from `output`) integrated together."""
    law, plant, params = _law_and_plant(exp, disturbance_n)

    def rhs(t, x):
        z, zd, lam, p = x
        ic = plant.coil_current([z, zd, lam])
        out = law.output(t, z, ic, p)
        dz, dzd, dlam = plant.deriv(t, z, zd, lam, out["v"] + excite(t))
        return [dz, dzd, dlam, law.filter_rate(out["e"], p)]
    sol = solve_ivp(rhs, (0.0, t_end), [*plant.x, law.p], method="Radau", rtol=1e-10, atol=1e-12,
                    dense_output=True)
    assert sol.success
    return law, plant, params, sol


def _terms(law, plant, params, x, t, true_lb: bool):
    """Every signal of (6.16)-(6.33) at state x (true L(z), B(z, i), R of the plant if true_lb)."""
    z, zd, lam, p = x
    i = plant.current([z, zd, lam])
    ic = i - params.i_pm_a
    if true_lb:
        law = copy.copy(law)
        law.model = copy.copy(law.model)
        law.model.inductance_h = inductance(z, plant.c)
        law.model.backemf_v_s_per_m = backemf_factor(z, i, plant.c)
        law.model.resistance_ohm = params.resistance_ohm
    out = law.output(t, z, ic, p)
    assert not out["ud_clipped"] and abs(ic) < law.s * params.i_pm_a
    eta = out["zeta"] - zd                                    # (6.16): e' + a1 e + a2 e_f
    out.update(eta=eta, i=i, ic=ic, z=z, zdot=zd, L=law.model.inductance_h, B=law.model.backemf_v_s_per_m)
    return out


@pytest.mark.parametrize("w1_form, holds", [("derived", True), ("printed", False)])
def test_open_loop_current_error_identity_6_31(w1_form, holds):
    """L eta_u' = 2 i v + W_1 phi_1 + Omega_0 - phi(z) eta  (6.31) along a simulated
    trajectory, with W_1 phi_1 as derived in controllers/maglev.py (and not as printed)."""
    exp = load_experiment("maglev-zd2")
    law, plant, params, sol = _closed_loop(exp, 2.0, excite=_excitation)
    h = 1e-6
    k, Ks = law.k, law.Ks
    residual, lhs_size = [], []
    for t in np.linspace(0.3, 2.0, 60):
        tm = _terms(law, plant, params, sol.sol(t), t, True)
        eta_u = lambda tt: _terms(law, plant, params, sol.sol(tt), tt, True)["eta_u"]   # noqa: E731
        lhs = tm["L"] * (eta_u(t + h) - eta_u(t - h)) / (2 * h)
        z, i, L, B = tm["z"], tm["i"], tm["L"], tm["B"]
        omega0 = (2 * i * B + L * z * z * Ks * (k * k + 1) + 1 / z ** 2 + L * 2 * z * tm["w"]) * tm["eta"]   # (6.33)
        # the voltage applied at this instant: (6.35) with the controller's estimates + excitation
        v = law.output(t, z, tm["ic"], sol.sol(t)[3])["v"] + _excitation(t)
        law_w1 = copy.copy(law)
        law_w1.w1_form = w1_form
        w1 = _terms(law_w1, plant, params, sol.sol(t), t, True)["W1phi1_hat"]
        rhs = 2 * i * v + w1 + omega0 - tm["eta"] / z ** 2
        residual.append(abs(lhs - rhs))
        lhs_size.append(abs(lhs))
    ratio = max(residual) / max(lhs_size)
    print(f"(6.31) {w1_form}: max residual {max(residual):.3g}, max |L eta_u'| {max(lhs_size):.3g}, ratio {ratio:.3g}")
    if holds:
        assert ratio < 1e-5
    else:
        assert ratio > 1e-3


@pytest.mark.parametrize("fd_n", [0.0, 3.0])
def test_open_loop_mechanical_identity_6_18(fd_n):
    """M eta' = M (z_d'' - g) + chi - M k a2 eta + phi(z) u  (6.18) with
    chi = M a1 (eta - a1 e - a2 e_f) + M a2 (-a3 e_f + a2 e) - F_d/(N^2 mu0 S): the print's
    (6.19) has +F_d, a sign slip (6.7) contradicts; with F_d = 3 N only the minus holds."""
    exp = load_experiment("maglev-zd1")
    law, plant, params, sol = _closed_loop(exp, 1.5, disturbance_n=fd_n)
    M = params.mass_kg / plant.c
    a1, a2, a3, k = law.a1, law.a2, law.a3, law.k
    h = 1e-6
    for t in np.linspace(0.3, 1.5, 25):
        tm = _terms(law, plant, params, sol.sol(t), t, False)
        eta = lambda tt: _terms(law, plant, params, sol.sol(tt), tt, False)["eta"]     # noqa: E731
        lhs = M * (eta(t + h) - eta(t - h)) / (2 * h)
        zd2 = law.traj.eval(t)[2]
        e, ef = tm["e"], tm["e_f"]
        chi = M * a1 * (tm["eta"] - a1 * e - a2 * ef) + M * a2 * (-a3 * ef + a2 * e) - fd_n / plant.c
        rhs = M * (zd2 - params.g) + chi - M * k * a2 * tm["eta"] + tm["i"] ** 2 / tm["z"] ** 2
        assert lhs == pytest.approx(rhs, rel=1e-6, abs=1e-3 * M * params.g * 1e-3)
        if fd_n:
            assert abs(lhs - (rhs + 2 * fd_n / plant.c)) > 1.0      # the printed sign does not hold


def test_filter_is_discretised_exactly():
    """The velocity-free filter is stiff (a T >> 2: forward Euler would diverge); the sampled
    law's step equals the exact solution of p' = -a p + b e for e held over the period."""
    exp = load_experiment("maglev-zd1")
    law = exp.make_law()
    T = exp.run.period_s
    assert law.a * T > 2.0
    law.reset(MaglevMeasurement(t=0.0, z=0.018, i_c=0.0))
    e_held = law.traj.eval(0.0)[0] - 0.0175
    p0 = law.p
    law.step(0.0, MaglevMeasurement(t=0.0, z=0.0175, i_c=0.0))
    ref = solve_ivp(lambda t, p: [law.filter_rate(e_held, p[0])], (0, T), [p0], method="Radau",
                    rtol=1e-12, atol=1e-14).y[0, -1]
    assert law.p == pytest.approx(ref, rel=1e-7)


# docs/maglev.md Sec. 7 (and the README): 20 s at 1 kHz, RMS / max of e after 5 s [m]
DOC_TRACKING = {"maglev-zd1": (3.44e-6, 8.00e-6), "maglev-zd2": (3.61e-6, 8.41e-6)}


@pytest.mark.parametrize("config", ["maglev-zd1", "maglev-zd2"])
def test_sampled_law_tracks_both_trajectories(config):
    """The documented 20 s figures with a factor 1.5 of margin (measured, deterministic:
    zd1 3.435/8.000 um, zd2 3.605/8.408 um; peak 16.49 V, 7.593/7.591 A at lift-off)."""
    exp = load_experiment(config).with_overrides(duration=20.0)
    rig, ctrl = run_offline(exp)
    s = ctrl.summary()
    doc_rms, doc_max = DOC_TRACKING[config]
    assert s["rms_error_after_5s_m"] <= 1.5 * doc_rms, s["rms_error_after_5s_m"]
    assert s["max_error_after_5s_m"] <= 1.5 * doc_max, s["max_error_after_5s_m"]
    assert s["peak_voltage_v"] == pytest.approx(16.49, rel=0.02)      # documented 16.5 V
    assert s["peak_coil_current_a"] == pytest.approx(7.59, rel=0.02)  # documented 7.6 A
    assert s["law_saturation_periods"] == {"ud_clipped_low": 0, "ud_clipped_high": 0, "ic_saturated": 0}
    assert s["clamp_counts"] == [0] and s["lost_periods"] == 0
    assert not rig.plant.at_magnet() and not rig.plant.on_stop()


def test_printed_gains_do_not_lift_the_body():
    """Sec. 6.4's k = 3.1, K_s = 8, a1 = 2 in SI units: no stiffness, the body stays down."""
    exp = load_experiment("maglev-zd1").with_overrides(duration=5.0)
    exp = exp.replace(laws={exp.law: {"k": 3.1, "K_s": 8, "K_u": 1.5, "alpha_1": 2, "alpha_2": 0.43, "alpha_3": 0.05}})
    rig, ctrl = run_offline(exp)
    assert abs(ctrl.results()["e"][-1]) > 3e-3           # 12.2 mm wanted, still near the 18 mm stop


def test_mass_estimate_error_leaves_the_predicted_offset():
    """Static offset of an M^ error (docs/maglev.md): e = -M~ g a/(K_s (a3 + k^2 a1))."""
    exp = load_experiment("maglev-zd1").with_overrides(duration=8.0)
    exp = exp.replace(model=copy.copy(exp.model))
    exp.model.mass_kg *= 1.1
    rig, ctrl = run_offline(exp)
    law = ctrl.law
    Mt = (5.0 - exp.model.mass_kg) / exp.model.c
    pred = -Mt * exp.model.g * law.a / (law.Ks * (law.a3 + law.k ** 2 * law.a1))
    e = ctrl.results()["e"][-1000:].mean()
    assert e == pytest.approx(pred, rel=0.05)


def test_watchdog_drops_the_voltage_and_the_body_leaves_the_set_point():
    """Commands stop at 4 s: after watchdog_s the amplifier outputs 0 V (latched); the PM
    keeps pulling and the unstable equilibrium is lost: the body ends on a contact."""
    exp = load_experiment("maglev-zd1").with_overrides(duration=4.0)
    rig, ctrl = run_offline(exp)
    assert not rig.plant.at_magnet() and not rig.plant.on_stop()
    for _ in range(3000):                             # 3 s without any command
        rig.sensor_frames()
        rig.advance()
    assert rig.watchdog_tripped and rig.watchdog_trips == 1
    tr = rig.truth()
    after = tr["t"] >= 4.0 + exp.run.watchdog_s + 2 * exp.run.period_s
    assert np.all(tr["v"][after] == 0.0) and not tr["amp_on"][after].any()
    assert rig.plant.at_magnet() or rig.plant.on_stop()
    st = rig.codec.frames.decode(rig.status_frame("RUNNING").arbitration_id, bytes(rig.status_frame("RUNNING").data))
    assert st.values["WatchdogTripped"] == 1 and (st.values["AtMagnet"] or st.values["OnStop"])


@pytest.mark.parametrize("dbc", ["maglev", "maglev_fd"])
def test_compiled_sensor_frames_equal_the_python_channels(dbc):
    """drivers/maglev.py sensor_frames_k (the rig's period) gives the frames of the dict path
    (GapSensor.code, CurrentSensor.code, encode_sensors: cantools-checked codecs), field by
    field, for phi below, inside and above the range, exact half-LSB ties and a saturated
    current; a non-finite current goes to the Python channels, which raise as before."""
    from psfb_hil.drivers.maglev import MaglevCodec
    from test_codecs import _FRAME_FIELDS
    g, c = GapSensor(), CurrentSensor()
    codec = MaglevCodec(g, c, VoltageAmplifier(), 0.003, dbc=dbc)
    assert codec.compiled and len(codec.sensor_messages(0, 0.01, 1.0)) == (1 if dbc == "maglev_fd" else 2)
    rng = np.random.default_rng(3)
    phis = list(rng.uniform(-0.002, 0.025, 300)) + [0.0, g.min_m, g.max_m, 0.0100002, 0.0100006, -1e9, np.inf,
                                                    -np.inf, np.nan]
    cur = list(rng.uniform(-30.0, 30.0, 300)) + [0.0, 0.0005, -0.0005, 0.0015, 25.0, 25.0004, 25.0006, -25.0006,
                                                 1e12, 0.0]
    for k, (phi, i_c) in enumerate(zip(phis, cur + [0.0] * len(phis))):
        fast = codec.sensor_messages(k & 0xF, phi, i_c)
        gc, gr = g.code(phi)
        ic, sat = c.code(i_c)
        ref = codec.encode_sensors(k & 0xF, gc, gr, ic, sat)
        assert [{f: getattr(m, f) for f in _FRAME_FIELDS} for m in fast] == \
            [{f: getattr(m, f) for f in _FRAME_FIELDS} for m in ref], (phi, i_c)
        assert codec.sensor_codes.tolist() == [gc, gr, ic, int(sat)]
    for bad in (np.nan, np.inf):
        with pytest.raises((ValueError, OverflowError)):
            codec.sensor_messages(0, 0.01, bad)


def test_compiled_rig_period_equals_the_plants_python_formulas():
    """virtual_rig/maglev_rig.py maglev_period_k: the truth row is the plant's force, L, B
    and disturbance of models/maglev.py and maglev_plant.py at t_k, the voltage the
    amplifier's (VoltageAmplifier.voltage, clamped and counted, 0 V when off), then one
    MaglevPlant.step; and the rig's sensor frames equal its Python channels' frames of the
    same state and noise draw (the counts of the flags alike)."""
    from psfb_hil.virtual_rig.maglev_plant import Disturbance
    exp = load_experiment("maglev-zd1")
    rig = exp.make_rig_core()
    rig.p.disturbance = Disturbance("sine", 3.0, 2.0, 0.0)
    rig.plant = MaglevPlant(rig.p)                   # the plant's par reads the disturbance
    ref = MaglevPlant(rig.p)
    amp = rig.amp
    rig.enabled[:] = True
    for k, code in enumerate([0, 1500, -2000, 9700, -9800, 300, 300, 300]):
        rig.applied[0] = code
        rig.enabled[0] = k != 6
        x0 = rig.plant.x.copy()
        rig.integrate()
        rig.k += 1
        v, cl = amp.voltage(code)
        on = k != 6
        row = rig.truth()
        z, zd, lam = x0
        i = ref.current(x0)
        want = [k * rig.T, z, zd, i - rig.p.i_pm_a, v if on else 0.0, force(z, i, ref.c), inductance(z, ref.c),
                backemf_factor(z, i, ref.c), rig.p.disturbance(k * rig.T), float(on)]
        assert [row[n][-1] for n in ("t", "z", "z_dot", "i_c", "v", "force", "L", "B", "disturbance")] == want[:9]
        assert bool(row["amp_on"][-1]) == on and bool(rig.clamped[0]) == cl
        ref.x = x0
        ref.step(v if on else 0.0, rig.T)
        assert np.array_equal(rig.plant.x, ref.x) and rig.plant.t == ref.t
    assert rig.clamp_counts[0] == 2
    # the sensor frames: the kernel's against the Python channels', the same draw
    rig.plant.x = [rig.p.l_pm_m + 0.0203, 0.0, rig.plant.x[2] * 40.0]        # above the range, current saturated
    for _ in range(3):
        before = (rig.gap_out_of_range, rig.current_saturated)
        fast = [bytes(m.data) for m in rig.sensor_frames()]
        counts = (rig.gap_out_of_range, rig.current_saturated)
        slow = [bytes(m.data) for m in rig._sensor_frames_py(rig._noise_row - 1)]     # the same draw
        assert fast == slow and counts == (before[0] + 1, before[1] + 1)
        assert (rig.gap_out_of_range, rig.current_saturated) == (before[0] + 2, before[1] + 2)


BAD = [
    ("rig_overrides", {"mechanics": {"mass_kg": -5}}, "mass_kg: must be > 0"),
    ("rig_overrides", {"stops": {"lower_gap_m": 0.002}}, "lower_gap_m"),
    ("rig_overrides", {"magnet": {"colour": "red"}}, "colour"),
    ("controller_overrides", {"model": {"resistance_ohm": "x"}}, "resistance_ohm"),
    ("controller_overrides", {"laws": {"maglev-psfb": {"ic_limit_fraction": 1.2}}}, "ic_limit_fraction"),
    ("controller", "pid", "unknown maglev law"),
    ("trajectory", {"kind": "zd3"}, "zd1 or zd2"),
]


@pytest.mark.parametrize("key, value, text", BAD)
def test_bad_maglev_configs_give_one_line_and_exit_2(tmp_path, key, value, text):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(json.dumps({"base": str(ROOT / "configs" / "maglev-zd1.yaml"), key: value}))
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "sim", "--config", str(cfg), "--out", str(tmp_path / "o"),
                        "--duration", "0.05", "--no-plot"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hil: error:") and text in lines[0], r.stderr


def test_tendon_only_commands_refuse_maglev_in_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "psfb_hil", "analyze", "maglev-zd1"], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "tendon rigs only" in r.stderr


@needs_netns
def test_lockstep_bus_run_equals_offline(tmp_path):
    """rig and controller as two processes over udp_multicast (private netns), lock-step:
    the same periods, bit for bit, as the offline loop; every frame logged and decodable."""
    out = tmp_path / "bus"
    cmd = in_private_netns([sys.executable, "-m", "psfb_hil", "run", "--config", "maglev-zd2", "--duration", "3",
                            "--out", str(out), "--bus-json", json.dumps(MULTICAST_BUS)])
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    bus = dict(np.load(out / "results.npz"))
    rig, ctrl = run_offline(load_experiment("maglev-zd2").with_overrides(duration=3.0))
    off = ctrl.results()
    for key in ("z", "e", "i_c", "v", "u_d"):
        assert np.array_equal(bus[key], off[key]), key
    s = json.loads((out / "summary.json").read_text())
    assert s["rig"]["missed_command_periods"] == 0 and s["lost_periods"] == 0
    assert s["sensor_frames"]["crc"] == 0 and s["sensor_frames"]["incomplete_sets"] == 0
    assert (out / "parameters.png").exists() and (out / "gap.png").exists()
    r2 = subprocess.run([sys.executable, "-m", "cantools", "decode", str(ROOT / "dbc" / "maglev.dbc")],
                        stdin=open(out / "frames.log"), capture_output=True, text=True, timeout=120)
    assert "RIG_GapSensor(" in r2.stdout and "CTRL_CoilVoltage(" in r2.stdout and "Unknown" not in r2.stdout
    assert math.isfinite(s["rms_error_m"])


def test_controller_period_frames_rows_and_faults_equal_the_python_codec():
    """The maglev controller core's period kernels (hil/rigs/maglev.py maglev_set_k,
    maglev_answer_k): every command frame equals the Python codec's frame of the recorded
    requested voltage (encode_command), every recorded voltage is the amplifier's for that
    code; a law that returns NaN trips law_nonfinite with that value, and from then on the
    rows are zero commands (v = 0, the set-point and e = z_d - z of the period, e_f NaN)."""
    exp = load_experiment("maglev-zd1").with_overrides(duration=0.4)
    rig, ctrl = exp.make_rig_core(), exp.make_controller_core()
    law, codec = ctrl.law, ctrl.codec
    step = law.step

    def nan_after(t, meas):
        cmd = step(t, meas)
        if t >= 0.3 - 1e-9:
            cmd.v = float("nan")
        return cmd
    law.step = nan_after
    rig.handle(ctrl.enable_frame(True))
    ctrl.sup.armed()
    sent = []
    for k in range(400):
        for f in rig.sensor_frames():
            for reply in ctrl.handle(f):
                sent.append((k, bytes(reply.data), reply.arbitration_id))
                rig.handle(reply)
        rig.advance()
    res = ctrl.results()
    assert len(res["t"]) == len(sent) == 400
    assert ctrl.sup.fault == "law_nonfinite" and "nan" in ctrl.sup.reason and ctrl.sup.fault_k == 300
    for (k, data, fid), vreq, v, ef, zd, e, z in zip(sent, res["v_requested"], res["v"], res["e_f"], res["z_d"],
                                                     res["e"], res["z"]):
        frame = codec.encode_command(k & 0xF, vreq)[0][0]
        assert (data, fid) == (bytes(frame.data), frame.arbitration_id)
        assert v == codec.amp.voltage(codec.amp.code(vreq)[0])[0]
        if k >= 300:
            assert vreq == 0.0 and math.isnan(ef) and zd == law.traj.eval(k * exp.run.period_s)[0] and e == zd - z
        else:
            assert math.isfinite(ef) and vreq != 0.0

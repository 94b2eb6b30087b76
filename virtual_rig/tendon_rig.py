"""The virtual tendon rig as a bus node core: plant + sensor emulation + amplifiers.

No I/O here: `sensor_frames()` returns the frames of the current period, `handle()`
takes any received frame, `advance()` integrates one period. The bus node
(virtual_rig/node.py) and the offline loop (hil/offline.py) drive the same object,
which is what makes a lock-step run over a bus equal the offline run.

Timing convention (both pacing modes): the frames of period k carry the state at
t_k = k T. With `command_delay_periods: 1` (default, what a real-time rig gives)
the command answering period k is applied over [t_{k+1}, t_{k+2}]; with 0 (lock-step
or offline only) over [t_k, t_{k+1}].

Numeric core (DESIGN.md, issue 16): the period's work is two kernels on arrays the core
owns: `tendon_sensor_set_k` (the tensions at t_k plus the load-cell noise, drawn from the
rig's generator in blocks of periods: the same stream as one draw per period, then the codec's
counts, codes and payloads, drivers/tendon_rig.py sensor_set_k; a period with fault injection
takes the Python codecs instead), and `tendon_period_k` (amplifier: code -> current -> torque with the clamp
flags and counts and the enables; the truth row of t_k into the preallocated record; the
plant's RK4 period) for the integration. The equations stay where they are: the tension and
the RK4 period are the plant's kernels (virtual_rig/tendon_plant.py), the amplifier's the one
below (drivers/channels.py Amplifier.current is its interpreted twin on single codes).
"""
from __future__ import annotations

import numpy as np

from psfb_hil.drivers.channels import Amplifier, Encoder, LoadCell
from psfb_hil.drivers.frames import frames_from
from psfb_hil.drivers.tendon_rig import DBC_NAME, TendonRigCodec, sensor_set_k
from psfb_hil.models.jit import kernel, register_warmup
from psfb_hil.virtual_rig.rig_core import RIG_STATES, RecordRows, RigCoreBase  # noqa: F401 - RIG_STATES re-exported
from psfb_hil.virtual_rig.tendon_plant import (PLANAR_TWO_LINK, TendonPlant, TendonRigParams, tendon_rk4_k,
                                               tendon_tension_k)



@kernel
def amplifier_torque_k(codes, enabled, on, apar, tau, clamped, clamp_counts):
    """Torque-mode amplifiers: current = code * lsb, clamped at +-i_max (flag and count per
    axis), torque = kt * current where the axis drives its set-point (enabled[i] and `on`:
    watchdog not tripped, no amplifier fault), else 0; apar = [kt, i_max, lsb]."""
    kt, imax, lsb = apar[0], apar[1], apar[2]
    for i in range(codes.shape[0]):
        cur = codes[i] * lsb
        c = abs(cur) > imax
        if c:
            cur = imax if cur > 0 else -imax
            clamp_counts[i] += 1
        clamped[i] = c
        tau[i] = kt * cur if (on and enabled[i]) else 0.0


# fbuf, the rig's float64 period buffer: [kt, i_max, lsb, tau (m), noisy (m), ld (m), noise std (m)]
_TAU = 3


@kernel
def tendon_sensor_k(x, n, par, fbuf, z):
    """The load cells' tensions at x plus noise: noisy = f(x) + noise_std * z, into fbuf."""
    m = z.shape[0]
    noisy = fbuf[_TAU + m:_TAU + 2 * m]
    std = fbuf[_TAU + 3 * m:_TAU + 4 * m]
    tendon_tension_k(x, n, m, par, noisy, fbuf[_TAU + 2 * m:_TAU + 3 * m])
    for i in range(m):
        noisy[i] = noisy[i] + std[i] * z[i]


@kernel
def tendon_sensor_set_k(x, n, par, fbuf, noise, row, motor_encoders, fpar, sb, stab, wire_bits, counter, out):
    """The period's sensor frames in one call: tendon_sensor_k with noise row `row` of the
    block, then the codec's sensor_set_k on q, theta (0 without motor encoders) and the noisy
    tensions; its status (0 = the payloads are in out)."""
    m = noise.shape[1]
    tendon_sensor_k(x, n, par, fbuf, noise[row])
    noisy = fbuf[_TAU + m:_TAU + 2 * m]
    if motor_encoders:
        return sensor_set_k(x[:n], x[2 * n:2 * n + m], noisy, fpar, sb, stab, wire_bits, n + m, counter, out)
    return sensor_set_k(x[:n], np.zeros(m), noisy, fpar, sb, stab, wire_bits, n + m, counter, out)


@kernel
def tendon_period_k(x, ibuf, bbuf, fbuf, on, model, par, period_s, substeps, work, rec, row, t):
    """One rig period: the amplifiers' torques for the applied codes (ibuf = [applied (m),
    clamp counts (m)], bbuf = [enabled (m), clamped (m)]), the truth row of t_k
    rec[row] = [t, x, tension(x), tau, output on], then the plant's RK4 period (x in place)."""
    m = ibuf.shape[0] // 2
    size = x.shape[0]
    n = (size - 2 * m) // 2
    tau = fbuf[_TAU:_TAU + m]
    enabled = bbuf[:m]
    amplifier_torque_k(ibuf[:m], enabled, on, fbuf[:3], tau, bbuf[m:], ibuf[m:])
    r = rec[row]
    r[0] = t
    for j in range(size):
        r[1 + j] = x[j]
    tendon_tension_k(x, n, m, par, r[1 + size:1 + size + m], work[6, :m])
    for i in range(m):
        r[1 + size + m + i] = tau[i]
        r[1 + size + 2 * m + i] = 1.0 if (on and enabled[i]) else 0.0
    tendon_rk4_k(x, tau, model, par, period_s, substeps, work)


class TendonRigCore(RigCoreBase):
    def __init__(self, params: TendonRigParams, period_s: float, delay_periods: int = 1,
                 watchdog_s: float = 0.05, lockstep: bool = True, channel: str | None = None,
                 dbc: str = DBC_NAME):
        self.p = params
        self._no_motor_counts = np.zeros(params.m)
        self.plant = TendonPlant(params)
        n, m = params.n, params.m
        self.encoder = Encoder(cpr=params.encoder_cpr)
        self.cells = [LoadCell(g, z) for g, z in zip(params.cell_gain, params.cell_zero)]
        self.amp = Amplifier(kt_nm_per_a=params.kt, i_max_a=params.i_max)
        codec = TendonRigCodec(params.n, m, self.encoder, self.cells, self.amp, channel=channel,
                               dbc=dbc)
        super().__init__(codec, period_s, delay_periods, watchdog_s, lockstep)
        self.rng = np.random.default_rng(params.seed)
        # the period's arrays, allocated once; the amplifier state of RigCoreBase becomes views
        # of three buffers so that the period kernel takes few arguments
        self._ibuf = np.zeros(2 * m, dtype=np.int64)
        self._bbuf = np.zeros(2 * m, dtype=bool)
        self._fbuf = np.zeros(_TAU + 4 * m)
        self.applied, self.clamp_counts = self._ibuf[:m], self._ibuf[m:]
        self.enabled, self.clamped = self._bbuf[:m], self._bbuf[m:]
        self._fbuf[:_TAU] = (self.amp.kt_nm_per_a, self.amp.i_max_a, self.amp.lsb_a)
        self._fbuf[_TAU + 3 * m:] = params.cell_noise
        self._apar = self._fbuf[:_TAU]
        self._noisy = self._fbuf[_TAU + m:_TAU + 2 * m]
        self.noise_rows(m)                                  # one load-cell draw per tendon and period
        self.size = 2 * (n + m)
        self._rec = RecordRows(1 + self.size + 3 * m)
        x = self.plant.x            # the plant's own array, advanced in place (views stay valid)
        self._xv = (x, x[:n], x[2 * n:2 * n + m])

    def _views(self):
        """(x, q, theta) as views of the plant's state."""
        return self._xv

    # ------------------------------------------------------------------ frames out
    def _cell_readings(self) -> np.ndarray:
        """Tensions at t_k plus this period's load-cell noise (one row of the generator's block)."""
        row = self._noise_index()                # first: it may draw a new block into self._noise
        z = self._noise[row]
        pl = self.plant
        tendon_sensor_k(self._xv[0], pl.n, pl.par, self._fbuf, z)
        return self._noisy

    def _sensor_angles(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, theta) the encoder frames carry: theta is 0 counts on a rig without motor
        encoders (TendonRigParams.motor_encoders)."""
        _, q, th = self._views()
        return q, (th if self.p.motor_encoders else self._no_motor_counts)

    def sensor_frames(self):
        inj, c = self.injector, self.codec
        if not inj and c.compiled:
            # the common period: tensions, noise, counts, codes and payloads in one kernel
            row, pl = self._noise_index(), self.plant
            s = tendon_sensor_set_k(self._xv[0], pl.n, pl.par, self._fbuf, self._noise, row, self.p.motor_encoders,
                                    c.fpar, c._sb, c._stab, c.encoder.wire_bits, self.k & 0xF, c.sensor_out)
            if s == 0:
                return frames_from(c._sensor_specs, c.channel)
            return c.sensor_frames_after(s, self.k & 0xF, *self._sensor_angles(), self._noisy)
        noisy = self._cell_readings()
        q, th = self._sensor_angles()
        if not inj:
            return c.sensor_messages(self.k & 0xF, q, th, noisy)
        self.inject_period()
        q, noisy = inj.tendon_values(self.k * self.T, q, noisy)
        links = [self.encoder.counts(v) for v in q]
        motors = [self.encoder.counts(v) for v in th]
        codes = [cl.code(v) for cl, v in zip(self.cells, noisy)]
        frames = c.encode_sensors(self.k & 0xF, links, motors, codes)
        return inj.frames(self.k * self.T, frames, self.k & 0xF,
                          lambda cn: c.encode_sensors(cn, links, motors, codes))

    def amplifier_torque(self, codes) -> np.ndarray:
        """Torques of the amplifiers for set-point codes (clamp flags and counts updated)."""
        tau = np.zeros(self.p.m)
        amplifier_torque_k(np.ascontiguousarray(codes, dtype=np.int64), self.enabled, self._on(), self._apar,
                           tau, self.clamped, self.clamp_counts)
        return tau

    def _on(self) -> bool:
        return not (self.watchdog_tripped or self.amp_fault)

    def integrate(self) -> None:
        """Integrate [t_k, t_k+1] with the applied (held) command; k is not advanced."""
        rec = self._rec
        if rec.n == rec.a.shape[0]:
            rec.grow()
        pl = self.plant
        tendon_period_k(self._xv[0], self._ibuf, self._bbuf, self._fbuf, not (self.watchdog_tripped or self.amp_fault),
                        pl.model_code, pl.par, self.T, pl.substeps, pl._work, rec.a, rec.n, self.k * self.T)
        rec.n += 1

    def truth(self) -> dict[str, np.ndarray]:
        n, m = self.p.n, self.p.m
        r = self._rec.rows
        if not len(r):
            x = np.zeros((0, 2 * (n + m)))
            return {"t": np.array([]), "q": x[:, :n], "qd": x[:, n:2 * n], "theta": x[:, 2 * n:2 * n + m],
                    "theta_d": x[:, 2 * n + m:], "tension": np.array([]), "tau_applied": np.array([]),
                    "amp_enabled": np.zeros((0, m), dtype=bool)}
        s = self.size
        x = r[:, 1:1 + s].copy()
        return {"t": r[:, 0].copy(), "q": x[:, :n], "qd": x[:, n:2 * n],
                "theta": x[:, 2 * n:2 * n + m], "theta_d": x[:, 2 * n + m:],
                "tension": r[:, 1 + s:1 + s + m].copy(), "tau_applied": r[:, 1 + s + m:1 + s + 2 * m].copy(),
                "amp_enabled": r[:, 1 + s + 2 * m:] != 0.0}


def _warm_up() -> None:
    """The rig's kernels on the 2-link/4-motor sizes (one specialisation: float64, int64 codes,
    bool enables)."""
    n, m = 2, 4
    size = 2 * (n + m)
    x, par = np.zeros(size), np.ones(7 + m * n + 8 * m)
    codes, en = np.zeros(m, dtype=np.int64), np.zeros(m, dtype=bool)
    apar = np.array([0.03, 11.0, 0.005])
    tau, cl, cc = np.zeros(m), np.zeros(m, dtype=bool), np.zeros(m, dtype=np.int64)
    fbuf = np.zeros(_TAU + 4 * m)
    tendon_sensor_k(x, n, par, fbuf, np.zeros(m))
    codec = TendonRigCodec(n, m, Encoder(), [LoadCell() for _ in range(m)], Amplifier())
    tendon_sensor_set_k(x, n, par, fbuf, np.zeros((2, m)), 1, True, codec.fpar, codec._sb, codec._stab,
                        codec.encoder.wire_bits, 1, codec.sensor_out)
    amplifier_torque_k(codes, en, True, apar, tau, cl, cc)
    tendon_period_k(x, np.zeros(2 * m, dtype=np.int64), np.zeros(2 * m, dtype=bool), fbuf, True, PLANAR_TWO_LINK,
                    par, 0.001, 4, np.zeros((7, size)), np.zeros((1, 1 + size + 3 * m)), 0, 0.0)

register_warmup("tendon rig", _warm_up)

"""Model structure of an n-link, m-tendon robot (1.2)-(1.4), shared by plant and laws.

This module holds *structure* only (how M, V_m, Y, f_t depend on states and on a
parameter vector). The numbers live elsewhere: the virtual rig gets the true ones
from its rig YAML, a controller its own estimates from its controller YAML.

    M(q) q'' + V_m(q, q') q' + F_d q' + G(q) + d_1 = -J_j^T f_t(l)      (1.2)
    J theta'' + B theta' + R_a f_t(l) + d_2 = tau_a                      (1.3)
    l' = J_j q' + R_a theta'                                             (1.4)

With constant J_j (4.4), (5.3), (5.4) the elongation integrates to
    l = J_j q + R_a theta + l_0,
where l_0 is the elongation at q = 0, theta = 0 (set by the tendon pre-tensioner).
The links are planar and horizontal, so G(q) = 0, as in (4.5).
"""
from __future__ import annotations

import numpy as np

from psfb_hil.models.jit import kernel, register_warmup

ONE_LINK, PLANAR_TWO_LINK = 0, 1          # link-model codes the kernels dispatch on


class LinkModel:
    """Link dynamics M(q), V_m(q, q') and regressor Y with Y phi_r = M q'' + V_m q' + F_d q'."""

    name = "abstract"
    n: int
    param_names: tuple[str, ...]
    code: int                          # the regressor kernels' model code (ONE_LINK, PLANAR_TWO_LINK)

    def mass_matrix(self, phi: np.ndarray, q: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def coriolis_times_qd(self, phi: np.ndarray, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """V_m(q, q') q'  (centripetal/Coriolis torque)."""
        raise NotImplementedError

    def friction(self, phi: np.ndarray) -> np.ndarray:
        """Diagonal of F_d."""
        raise NotImplementedError

    def regressor(self, q, qd, qdd) -> np.ndarray:
        """Y(q, q', q'') of (1.10); (4.5)-(4.7) for the planar two-link arm."""
        raise NotImplementedError

    def regressor_dot(self, q, qd, qdd, qddd) -> np.ndarray:
        """dY/dt along a trajectory with derivatives q', q'', q'''."""
        raise NotImplementedError


class OneLink(LinkModel):
    """One revolute link: M = p_1, V_m = 0, F_d = f_d1; phi_r = [p_1, f_d1]."""

    name = "one_link"
    n = 1
    param_names = ("p1", "fd1")

    def mass_matrix(self, phi, q):
        return np.array([[phi[0]]])

    def coriolis_times_qd(self, phi, q, qd):
        return np.zeros(1)

    def friction(self, phi):
        return np.array([phi[1]])

    code = ONE_LINK

    def regressor(self, q, qd, qdd):
        return _call_regressor(self, regressor_into, q, qd, qdd)

    def regressor_dot(self, q, qd, qdd, qddd):
        return _call_regressor(self, regressor_dot_into, q, qd, qdd, qddd)


class PlanarTwoLink(LinkModel):
    """Planar two-link arm of (4.1)-(4.3); phi_r = [p_1, p_2, p_3, f_d1, f_d2]."""

    name = "planar_two_link"
    n = 2
    param_names = ("p1", "p2", "p3", "fd1", "fd2")

    def mass_matrix(self, phi, q):
        c2 = np.cos(q[1])
        p1, p2, p3 = phi[0], phi[1], phi[2]
        return np.array([[p1 + 2 * p3 * c2, p2 + p3 * c2],
                         [p2 + p3 * c2, p2]])                            # (4.1)

    def coriolis_times_qd(self, phi, q, qd):
        s2 = np.sin(q[1])
        p3 = phi[2]
        # V_m of (4.2) times q'
        return np.array([-p3 * s2 * qd[1] * qd[0] - p3 * s2 * (qd[0] + qd[1]) * qd[1],
                         p3 * s2 * qd[0] * qd[0]])

    def friction(self, phi):
        return np.array([phi[3], phi[4]])                                # (4.3)

    code = PLANAR_TWO_LINK

    def regressor(self, q, qd, qdd):
        return _call_regressor(self, regressor_into, q, qd, qdd)

    def regressor_dot(self, q, qd, qdd, qddd):
        return _call_regressor(self, regressor_dot_into, q, qd, qdd, qddd)


def _call_regressor(model, fn, *vectors):
    """Run a regressor kernel on vectors promoted to one dtype (float64 or complex128)."""
    dt: type[np.float64] | type[np.complex128]
    args: tuple[np.ndarray, ...] | list[np.ndarray]
    if all(type(v) is np.ndarray and v.dtype == np.float64 for v in vectors):
        dt, args = np.float64, vectors                  # the hot path: real, already arrays
    else:
        cplx = any(np.iscomplexobj(v) for v in vectors)
        dt = np.complex128 if cplx else np.float64
        args = [np.ascontiguousarray(v, dtype=dt) for v in vectors]
    out = np.empty((model.n, len(model.param_names)), dtype=dt)
    return fn(model.code, *args, out)


@kernel
def regressor_into(code, q, qd, qdd, out):
    """Y(q, q', q'') of (1.10) into out (n x p); (4.5)-(4.7) for the planar two-link arm.
    Type-generic: complex-step checks run this same source."""
    if code == ONE_LINK:
        out[0, 0] = qdd[0]
        out[0, 1] = qd[0]
        return out
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    out[0, 0] = qdd[0]
    out[0, 1] = qdd[1]
    out[0, 2] = (2 * qdd[0] + qdd[1]) * c2 - qd[1] * s2 * (2 * qd[0] + qd[1])   # (4.6)
    out[0, 3] = qd[0]
    out[0, 4] = 0.0
    out[1, 0] = 0.0
    out[1, 1] = qdd[0] + qdd[1]
    out[1, 2] = qdd[0] * c2 + qd[0] * qd[0] * s2                                # (4.7)
    out[1, 3] = 0.0
    out[1, 4] = qd[1]                                                            # (4.5)
    return out


@kernel
def regressor_dot_into(code, q, qd, qdd, qddd, out):
    """dY/dt along a trajectory with derivatives q', q'', q''' (time derivative of (4.5)-(4.7))."""
    if code == ONE_LINK:
        out[0, 0] = qddd[0]
        out[0, 1] = qdd[0]
        return out
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    w = qd[1]                                    # q2'
    a = 2 * qdd[0] + qdd[1]
    b = 2 * qd[0] + qd[1]
    out[0, 0] = qddd[0]
    out[0, 1] = qddd[1]
    out[0, 2] = ((2 * qddd[0] + qddd[1]) * c2 - a * s2 * w
                 - (qdd[1] * s2 + w * w * c2) * b - w * s2 * a)
    out[0, 3] = qdd[0]
    out[0, 4] = 0.0
    out[1, 0] = 0.0
    out[1, 1] = qddd[0] + qddd[1]
    out[1, 2] = qddd[0] * c2 - qdd[0] * s2 * w + 2 * qd[0] * qdd[0] * s2 + qd[0] ** 2 * c2 * w
    out[1, 3] = 0.0
    out[1, 4] = qdd[1]
    return out


def _warm():
    for lm in (OneLink(), PlanarTwoLink()):
        for z in (np.full(lm.n, 0.1), np.full(lm.n, 0.1 + 1e-30j)):
            lm.regressor(z, z, z)
            lm.regressor_dot(z, z, z, z)


LINK_MODELS: dict[str, type[LinkModel]] = {m.name: m for m in (OneLink, PlanarTwoLink)}


def tendon_force(l: np.ndarray, s2: np.ndarray, s3: np.ndarray) -> np.ndarray:
    """f_t,i = s2 l + s3 l^3 for l >= 0, else 0.                           (4.8), (5.1)"""
    lp = np.maximum(l, 0.0)
    return s2 * lp + s3 * lp ** 3


def tendon_stiffness(l: np.ndarray, s2: np.ndarray, s3: np.ndarray) -> np.ndarray:
    """d f_t,i / d l_i (0 on the slack branch)."""
    lp = np.maximum(l, 0.0)
    return np.where(l >= 0.0, s2 + 3 * s3 * lp ** 2, 0.0)


def tendon_elongation(f: np.ndarray, s2: np.ndarray, s3: np.ndarray) -> np.ndarray:
    """Inverse of (5.1) on the taut branch: the l >= 0 with s2 l + s3 l^3 = f (f >= 0)
    (`tendon_inverse_into`; any shape broadcast against s2, s3)."""
    f, s2, s3 = np.broadcast_arrays(np.asarray(f, dtype=float), np.asarray(s2, dtype=float),
                                    np.asarray(s3, dtype=float))
    shape = f.shape
    f, s2, s3 = (np.ascontiguousarray(v).reshape(-1) for v in (f, s2, s3))
    return tendon_inverse_into(f, s2, s3, np.empty(f.shape[0])).reshape(shape)


@kernel
def tendon_inverse_into(f, s2, s3, out):
    """Inverse of (5.1) on the taut branch: the l >= 0 with s2 l + s3 l^3 = max(f, 0)
    (Cardano; one real root because s2, s3 > 0). Real input only (a measured tension)."""
    for i in range(f.shape[0]):
        fi = f[i] if f[i] > 0.0 else 0.0
        p = s2[i] / s3[i]
        qq = -fi / s3[i]
        disc = np.sqrt((qq / 2) ** 2 + (p / 3) ** 3)
        out[i] = np.cbrt(-qq / 2 + disc) + np.cbrt(-qq / 2 - disc)
    return out



def positive_null_vector(jj_t: np.ndarray) -> np.ndarray:
    """A vector n > 0 with J_j^T n = 0 (Assumption 1.2), scaled so max(n) = 1.

    The ones vector is projected onto the null space of J_j^T; for the rigs of the
    thesis (5.3), (5.4), (4.4) that projection is the ones vector itself. Raises
    ValueError when the projection has a non-positive entry (no bias tension can then
    keep every tendon taut without moving the links)."""
    n_links, m = jj_t.shape
    u, s, vt = np.linalg.svd(jj_t)
    rank = int(np.sum(s > 1e-12 * max(1.0, s.max())))
    if rank < n_links:
        raise ValueError(f"J_j has rank {rank} < n = {n_links} (Assumption 1.1 fails)")
    null = vt[rank:].T                      # m x (m - rank)
    if null.shape[1] == 0:
        raise ValueError("J_j^T has no null space: m must exceed n for bias tension")
    v = null @ (null.T @ np.ones(m))
    if np.any(v <= 1e-9 * np.abs(v).max()):
        raise ValueError("no positive bias vector in the null space of J_j^T "
                         "(Assumption 1.2 fails for this Jacobian)")
    return v / v.max()


register_warmup("link regressors", _warm)

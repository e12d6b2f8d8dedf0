"""The UAV model of paper section 2.3: a 7-state kinematic point mass with first-order lags.

Pure functions over a fleet in struct-of-arrays form, compiled with numba (one scalar loop over
vehicles, so a fleet of N gives bit-for-bit the same numbers as N single-vehicle runs).

Frame and signs (one convention for the whole project): positions in local ENU — x east [m],
y north [m], z up [m]; heading psi is the compass heading, clockwise from north [rad]; flight-path
angle gamma is positive climbing [rad]; bank phi is positive right wing down [rad]. With these,
the paper's NED equations (2)-(5) read

    x' = v cos(gamma) sin(psi),  y' = v cos(gamma) cos(psi),  z' = v sin(gamma),
    psi' = g tan(phi) / v,

i.e. (x_N, y_E, z_D) of the paper = (y, x, -z) here; NED appears only at the MAVLink edge.

State array ``(N, 7)``: columns X, Y, Z [m], PSI, GAMMA, PHI [rad], V [m/s].
Reference array ``(N, 3)``: columns GAMMA_REF, PHI_REF [rad], V_REF [m/s].
Parameter array ``(N, 8)``: see :class:`ModelParams`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from companion.vehicles import VehicleClass

G = 9.80665  # standard gravity [m/s^2]
X, Y, Z, PSI, GAMMA, PHI, V = range(7)
GAMMA_REF, PHI_REF, V_REF = range(3)
# parameter columns
TAU_GAMMA, TAU_PHI, TAU_V, V_MIN, V_MAX, PHI_MAX, GAMMA_MIN, GAMMA_MAX = range(8)


@dataclass(frozen=True)
class ModelParams:
    """Per-vehicle model parameters as one ``(N, 8)`` float64 array.

    Columns: tau_gamma, tau_phi, tau_v [s]; v_min, v_max [m/s]; phi_max, gamma_min,
    gamma_max [rad].
    """

    array: np.ndarray

    @classmethod
    def from_classes(cls, classes: Sequence[VehicleClass]) -> ModelParams:
        """Stack vehicle classes (one per vehicle) into a parameter array."""
        rows = [[c.tau_gamma, c.tau_phi, c.tau_v, c.v_min, c.v_max, c.phi_max, c.gamma_min,
                 c.gamma_max] for c in classes]
        return cls(np.ascontiguousarray(np.array(rows, dtype=np.float64).reshape(-1, 8)))

    def scaled(self, tau_factor: np.ndarray) -> ModelParams:
        """Copy with the three time constants multiplied by ``tau_factor`` ((N,) or (N, 3))."""
        out = self.array.copy()
        out[:, :3] *= np.asarray(tau_factor, dtype=np.float64).reshape(len(out), -1)
        return ModelParams(out)

    def __len__(self) -> int:
        return len(self.array)


@njit(cache=True, nogil=True, inline="always")
def _deriv(x, y, z, psi, gamma, phi, v, gamma_ref, phi_ref, v_ref, tau_gamma, tau_phi, tau_v):
    """Time derivative of one vehicle's state (eqs 2-8 in the ENU/compass convention), as a
    7-tuple in state order. Scalars in and out: no arrays per stage, so the compiler keeps a
    whole RK4 step in registers (2.5x faster than array stages, the same numbers)."""
    cg = np.cos(gamma)
    return (v * cg * np.sin(psi), v * cg * np.cos(psi), v * np.sin(gamma), G * np.tan(phi) / v,
            (gamma_ref - gamma) / tau_gamma, (phi_ref - phi) / tau_phi, (v_ref - v) / tau_v)


@njit(cache=True, nogil=True)
def derivatives(state: np.ndarray, refs: np.ndarray, params: np.ndarray) -> np.ndarray:
    """State derivatives of a fleet.

    Parameters
    ----------
    state : (N, 7) float64
    refs : (N, 3) float64
    params : (N, 8) float64

    Returns
    -------
    (N, 7) float64 time derivatives (units of the state per second).
    """
    out = np.empty_like(state)
    for i in range(state.shape[0]):
        s, r, p = state[i], refs[i], params[i]
        d = _deriv(s[X], s[Y], s[Z], s[PSI], s[GAMMA], s[PHI], s[V], r[GAMMA_REF], r[PHI_REF],
                   r[V_REF], p[TAU_GAMMA], p[TAU_PHI], p[TAU_V])
        for j in range(7):
            out[i, j] = d[j]
    return out


@njit(cache=True, nogil=True, inline="always")
def rk4_one(x, y, z, psi, gamma, phi, v, gamma_ref, phi_ref, v_ref, tau_gamma, tau_phi, tau_v,
            dt):
    """One vehicle's classical RK4 step of ``dt`` [s], references held: the new state as a
    7-tuple in state order (heading wrapped to [-pi, pi))."""
    h = 0.5 * dt
    a = _deriv(x, y, z, psi, gamma, phi, v, gamma_ref, phi_ref, v_ref, tau_gamma, tau_phi, tau_v)
    b = _deriv(x + h * a[0], y + h * a[1], z + h * a[2], psi + h * a[3], gamma + h * a[4],
               phi + h * a[5], v + h * a[6],
               gamma_ref, phi_ref, v_ref, tau_gamma, tau_phi, tau_v)
    m = _deriv(x + h * b[0], y + h * b[1], z + h * b[2], psi + h * b[3], gamma + h * b[4],
               phi + h * b[5], v + h * b[6],
               gamma_ref, phi_ref, v_ref, tau_gamma, tau_phi, tau_v)
    e = _deriv(x + dt * m[0], y + dt * m[1], z + dt * m[2], psi + dt * m[3], gamma + dt * m[4],
               phi + dt * m[5], v + dt * m[6],
               gamma_ref, phi_ref, v_ref, tau_gamma, tau_phi, tau_v)
    w = dt / 6.0
    psi_new = psi + w * (a[3] + 2.0 * b[3] + 2.0 * m[3] + e[3])
    # the lag cannot cross v_ref, and v_ref >= v_min > 0; guard against round-off only
    return (x + w * (a[0] + 2.0 * b[0] + 2.0 * m[0] + e[0]),
            y + w * (a[1] + 2.0 * b[1] + 2.0 * m[1] + e[1]),
            z + w * (a[2] + 2.0 * b[2] + 2.0 * m[2] + e[2]),
            (psi_new + np.pi) % (2.0 * np.pi) - np.pi,
            gamma + w * (a[4] + 2.0 * b[4] + 2.0 * m[4] + e[4]),
            phi + w * (a[5] + 2.0 * b[5] + 2.0 * m[5] + e[5]),
            max(v + w * (a[6] + 2.0 * b[6] + 2.0 * m[6] + e[6]), 1e-3))


@njit(cache=True, nogil=True)
def step(state: np.ndarray, refs: np.ndarray, params: np.ndarray, dt: float) -> np.ndarray:
    """Advance a fleet by ``dt`` seconds with classical RK4, references held over the step.

    Parameters
    ----------
    state : (N, 7) float64
    refs : (N, 3) float64
        Commanded gamma [rad], phi [rad], v [m/s]; the caller keeps them within limits
        (see :func:`clamp_refs`).
    params : (N, 8) float64
    dt : float
        Step [s].

    Returns
    -------
    (N, 7) float64 new state (heading wrapped to [-pi, pi)).
    """
    out = np.empty_like(state)
    for i in range(state.shape[0]):
        s, r, p = state[i], refs[i], params[i]
        new = rk4_one(s[X], s[Y], s[Z], s[PSI], s[GAMMA], s[PHI], s[V], r[GAMMA_REF],
                      r[PHI_REF], r[V_REF], p[TAU_GAMMA], p[TAU_PHI], p[TAU_V], dt)
        for j in range(7):
            out[i, j] = new[j]
    return out


@njit(cache=True, nogil=True, inline="always")
def clamp_one(gamma_ref, phi_ref, v_ref, p):
    """One vehicle's references (gamma [rad], phi [rad], v [m/s]) saturated to its limits
    ``p`` (8,), as a 3-tuple."""
    return (min(max(gamma_ref, p[GAMMA_MIN]), p[GAMMA_MAX]),
            min(max(phi_ref, -p[PHI_MAX]), p[PHI_MAX]), min(max(v_ref, p[V_MIN]), p[V_MAX]))


@njit(cache=True, nogil=True)
def clamp_refs(refs: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Saturate references to each vehicle's limits; (N, 3) in, (N, 3) out."""
    out = np.empty_like(refs)
    for i in range(refs.shape[0]):
        out[i, GAMMA_REF], out[i, PHI_REF], out[i, V_REF] = clamp_one(
            refs[i, GAMMA_REF], refs[i, PHI_REF], refs[i, V_REF], params[i])
    return out


@njit(cache=True, nogil=True)
def velocity(state: np.ndarray) -> np.ndarray:
    """(N, 3) air-relative velocity in ENU [m/s] of (N, 7) states (eqs 2-4)."""
    out = np.empty((state.shape[0], 3))
    for i in range(state.shape[0]):
        s = state[i]
        cg = np.cos(s[GAMMA])
        out[i, 0] = s[V] * cg * np.sin(s[PSI])
        out[i, 1] = s[V] * cg * np.cos(s[PSI])
        out[i, 2] = s[V] * np.sin(s[GAMMA])
    return out


def initial_state(start: np.ndarray, heading: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """(N, 7) state in level, wings-level flight at ``start`` (N, 3) [m], heading [rad], speed."""
    n = len(start)
    s = np.zeros((n, 7))
    s[:, :3] = start
    s[:, PSI] = heading
    s[:, V] = speed
    return s

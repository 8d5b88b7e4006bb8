"""Sensor models: what a flight computer reads from the flux-pinned body, predicted by the
image model.

Kinds (:data:`SENSOR_KINDS`), each a named signal per channel with a unit:

* ``"pose"`` — relative pose (camera / fiducial): the chaser's centre-of-mass position in
  the target frame (m) and its attitude (a quaternion; its error is a body-axis rotation
  vector, rad). With a fixed target the target frame is the inertial frame.
* ``"gyro"`` — body-frame angular rate (rad/s).
* ``"accelerometer"`` — body-frame specific force at the centre of mass (m/s²): every
  force but gravity, over the mass (image force, thrust, loads, damping).
* ``"hall"`` — a single-axis Hall probe at a point (T): the component along its axis of
  the field of the magnets and of their frozen and mobile images (eqs. 4–9), the sources
  of :meth:`~fpcontrol.plant.interface.Interface.field_sources`. The flux-pinned well
  itself becomes a position sensor.
* ``"magnetometer"`` — the same field, three axes (T).

Field sensors are mounted on the target (a fixed point and axis in the target frame) or on
the chaser (body frame; they then also read the chaser's own magnets, a constant).

One definition of every measurement :func:`measure` serves the truth of a simulation (the
perturbed model of a Monte Carlo run), the estimator's prediction (the nominal model) and,
on the CasADi back end (:func:`field_at`), automatic differentiation; the closed-form
Jacobians (:func:`measurement_jacobian`, the chain rule through
:func:`~fpcontrol.plant.jacobians.pair_field_jacobians` with ``δm_mobile = S δm``, eq. 15)
are tested against that AD. :func:`linear_outputs` gives the ``C``, ``D`` rows of the
linear plant.

Noise, bias, quantization, dropouts, outages and latency belong to the sensor
(:class:`Sensor`); :class:`SensorSimulator` applies them to a batch of runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import DesignError, ModelError
from .backends import NUMPY, Backend
from .dipole import dipole_field
from .rotations import (
    compose_rotation_vector,
    quaternion_to_rotvec,
    rotation_matrix,
    rotation_matrix_components,
    rotvec_to_quaternion,
    small_rotation,
)
from .states import LINEAR_STATE_NAMES

__all__ = [
    "SENSOR_KINDS",
    "MOUNTS",
    "Sensor",
    "SensorSuite",
    "SensorSimulator",
    "Delivery",
    "field_at",
    "field_jacobian",
    "measure",
    "measure_many",
    "residual",
    "measurement_jacobian",
    "linear_outputs",
    "check_placement",
    "MIN_PROBE_DISTANCE_M",
]

#: Sensor kinds.
SENSOR_KINDS = ("pose", "gyro", "accelerometer", "hall", "magnetometer", "states")
#: Where a field sensor may be mounted.
MOUNTS = ("target", "chaser")
#: Smallest distance of a field sensor from a dipole of unknown size (``Magnet.radius`` 0), m:
#: closer, a point dipole's field (1/r³) is outside any probe's range and the model's.
MIN_PROBE_DISTANCE_M = 1e-3

_CHANNELS = {
    "pose": (("x", "m"), ("y", "m"), ("z", "m"), ("theta_x", "rad"), ("theta_y", "rad"),
             ("theta_z", "rad")),
    "gyro": (("omega_x", "rad/s"), ("omega_y", "rad/s"), ("omega_z", "rad/s")),
    "accelerometer": (("ax", "m/s^2"), ("ay", "m/s^2"), ("az", "m/s^2")),
    "hall": (("B", "T"),),
    "magnetometer": (("Bx", "T"), ("By", "T"), ("Bz", "T")),
}


@dataclass(frozen=True)
class Sensor:
    """One sensor: what it measures, when, and how badly (SI inside).

    Parameters
    ----------
    name : str
        Unique label; output names are ``<name>_<channel>``.
    kind : str
        One of :data:`SENSOR_KINDS`.
    noise_std : (p,) array
        White-noise standard deviation per channel and sample, channel units (m, rad,
        rad/s, m/s², T). Zero only for the ideal ``"states"`` selection.
    period_samples : int
        Samples of the control period between two measurements (1: every sample).
    latency_samples : int
        Samples between the capture and the delivery of a measurement.
    bias_std : (p,) array
        Standard deviation of the constant turn-on bias per channel (0: none).
    bias_walk : (p,) array
        Bias random walk per channel, channel unit per √s (0: none).
    quantization : (p,) array
        Resolution per channel (0: none).
    dropout : float
        Probability that a measurement is lost, in [0, 1).
    outages : tuple of (float, float)
        Windows ``[start, end)`` (s) of capture times without measurements.
    position : (3,) array, m
        Field sensors: the point (target frame, or chaser body frame).
    axis : (3,) array
        Hall probe: the measured field direction (same frame), unit.
    mount : {"target", "chaser"}
        Field sensors: what carries them.
    states : tuple of str
        ``"states"`` kind: the linear states selected (the ideal sensor of the legacy
        ``[sensors] outputs`` form).
    """

    name: str
    kind: str
    noise_std: np.ndarray = field(default_factory=lambda: np.zeros(0))
    period_samples: int = 1
    latency_samples: int = 0
    bias_std: np.ndarray | None = None
    bias_walk: np.ndarray | None = None
    quantization: np.ndarray | None = None
    dropout: float = 0.0
    outages: tuple = ()
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    mount: str = "target"
    states: tuple = ()

    def __post_init__(self):
        what = f"sensor {self.name!r}"
        if self.kind not in SENSOR_KINDS:
            raise DesignError(f"{what} kind = {self.kind!r} must be one of {', '.join(SENSOR_KINDS)}")
        if self.kind == "states":
            bad = [s for s in self.states if s not in LINEAR_STATE_NAMES]
            if bad or not self.states:
                raise DesignError(f"{what} states = {list(self.states)} must name linear states "
                                  f"({', '.join(LINEAR_STATE_NAMES)})")
        p = self.n_channels
        for attr in ("noise_std", "bias_std", "bias_walk", "quantization"):
            v = getattr(self, attr)
            v = np.zeros(p) if v is None or np.size(v) == 0 else np.broadcast_to(
                np.asarray(v, dtype=float), (p,)).copy()
            if not np.all(np.isfinite(v)) or np.any(v < 0):
                raise DesignError(f"{what} {attr} = {v.tolist()} must be finite and >= 0")
            object.__setattr__(self, attr, v)
        for attr in ("period_samples", "latency_samples"):
            v = getattr(self, attr)
            if isinstance(v, bool) or int(v) != v or v < (1 if attr == "period_samples" else 0):
                raise DesignError(f"{what} {attr} = {v!r} must be a whole number of samples")
            object.__setattr__(self, attr, int(v))
        if not (0.0 <= self.dropout < 1.0):
            raise DesignError(f"{what} dropout = {self.dropout!r} must be in [0, 1)")
        if self.mount not in MOUNTS:
            raise DesignError(f"{what} mount = {self.mount!r} must be one of {', '.join(MOUNTS)}")
        object.__setattr__(self, "position", np.asarray(self.position, dtype=float).reshape(3))
        a = np.asarray(self.axis, dtype=float).reshape(3)
        na = float(np.linalg.norm(a))
        if not na > 0:
            raise DesignError(f"{what} axis = {a.tolist()} must be non-zero")
        object.__setattr__(self, "axis", a / na)
        object.__setattr__(self, "outages", tuple((float(a0), float(a1)) for a0, a1 in self.outages))

    # ------------------------------------------------------------------ names
    @property
    def channels(self) -> tuple[str, ...]:
        if self.kind == "states":
            return tuple(self.states)
        return tuple(c for c, _ in _CHANNELS[self.kind])

    @property
    def units(self) -> tuple[str, ...]:
        if self.kind == "states":
            from .states import LINEAR_STATE_UNIT

            return tuple(LINEAR_STATE_UNIT[s] for s in self.states)
        return tuple(u for _, u in _CHANNELS[self.kind])

    @property
    def n_channels(self) -> int:
        return len(self.channels)

    @property
    def output_names(self) -> tuple[str, ...]:
        """python-control output names: ``<name>_<channel>`` (the states kind keeps the
        state names, as the legacy ``[sensors] outputs``)."""
        if self.kind == "states":
            return tuple(self.states)
        return tuple(f"{self.name}_{c}" for c in self.channels)

    @property
    def has_bias(self) -> bool:
        """Whether an estimator needs bias states for this sensor."""
        return bool(np.any(self.bias_std > 0) or np.any(self.bias_walk > 0))

    @property
    def raw_size(self) -> int:
        """Entries of one raw measurement (the pose carries a quaternion: 7)."""
        return 7 if self.kind == "pose" else self.n_channels

    def available(self, k: int, sample_time: float) -> bool:
        """Whether a measurement is captured at sample ``k`` (schedule and outages)."""
        if k % self.period_samples:
            return False
        t = k * sample_time
        return not any(a0 <= t < a1 for a0, a1 in self.outages)


@dataclass(frozen=True)
class SensorSuite:
    """The sensors of a design, in order.

    Parameters
    ----------
    sensors : tuple of Sensor
    legacy : bool
        Made from the legacy ``[sensors] outputs`` state selection (one ideal
        ``"states"`` sensor).
    """

    sensors: tuple = ()
    legacy: bool = False

    def __post_init__(self):
        names = [s.name for s in self.sensors]
        if len(set(names)) != len(names):
            raise DesignError(f"sensor names {names} must be unique")

    def __iter__(self):
        return iter(self.sensors)

    def __len__(self) -> int:
        return len(self.sensors)

    def __getitem__(self, i):
        return self.sensors[i]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.sensors)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(n for s in self.sensors for n in s.output_names)

    @property
    def output_units(self) -> tuple[str, ...]:
        return tuple(u for s in self.sensors for u in s.units)

    @property
    def state_selection(self) -> tuple[str, ...] | None:
        """The legacy state selection, or None."""
        if self.legacy:
            return tuple(self.sensors[0].states)
        return None

    def without(self, name: str) -> SensorSuite:
        """The suite without sensor ``name``."""
        if name not in self.names:
            raise DesignError(f"no sensor {name!r}; the suite has {', '.join(self.names)}")
        return SensorSuite(tuple(s for s in self.sensors if s.name != name), self.legacy)


# ---------------------------------------------------------------------------- field
def _field_points(sensor_points, r, q, R, be: Backend, mount: str):
    C = be.const
    pts = np.asarray(sensor_points, dtype=float).reshape(-1, 3)
    if mount == "target":
        return tuple(C(pts[:, c].copy()) for c in range(3)), pts.shape[0]
    L = be.lift
    P = tuple(L(r[c]) + L(R[c][0]) * C(pts[:, 0].copy()) + L(R[c][1]) * C(pts[:, 1].copy())
              + L(R[c][2]) * C(pts[:, 2].copy()) for c in range(3))
    return P, pts.shape[0]


def field_at(interface, points, r, q, u=None, backend: Backend = NUMPY, *, mount: str = "target"):
    """Field of the magnets and their images at points, on component tuples, T.

    Parameters
    ----------
    interface : Interface
        The image model (or a stacked batch of them).
    points : (P, 3) array, m
        Target frame (``mount="target"``, the inertial frame of a fixed target) or chaser
        body frame (``"chaser"``).
    r : 3-tuple, m
        Centre-of-mass position components.
    q : 4-tuple
        Attitude components, scalar last.
    u : tuple of components, optional
        Inputs (electromagnet currents change the moments).
    backend : Backend
        :data:`~fpcontrol.plant.backends.NUMPY` or :data:`~fpcontrol.plant.backends.CASADI`.
    mount : {"target", "chaser"}
        Frame of the points and of the result.

    Returns
    -------
    3-tuple
        Field components per point (``(..., P)`` numpy arrays or a CasADi column), in the
        target frame or, on the chaser, in body axes.
    """
    be = backend
    R = rotation_matrix_components(q)
    P, n_pts = _field_points(points, r, q, R, be, mount)
    B = [0.0, 0.0, 0.0]
    for pos, mom, n_src in interface.field_sources(r, q, u, be):
        ip = np.repeat(np.arange(n_pts), n_src)
        js = np.tile(np.arange(n_src), n_pts)
        rho = tuple(be.gather(P[c], ip) - be.gather(pos[c], js) for c in range(3))
        mm = tuple(be.gather(mom[c], js) for c in range(3))
        Bp = dipole_field(mm, rho, be)
        for c in range(3):
            B[c] = B[c] + be.block_sum(Bp[c], n_pts, n_src)
    if mount == "chaser":
        L = be.lift
        B = [L(R[0][c]) * B[0] + L(R[1][c]) * B[1] + L(R[2][c]) * B[2] for c in range(3)]
    return tuple(B)


def field_jacobian(interface, points, position, quaternion, u=None, *, mount: str = "target"):
    """Field at points (:func:`field_at`) and its closed-form Jacobian, one pose.

    Parameters
    ----------
    interface : Interface
    points : (P, 3) array, m
    position : (3,) array, m
    quaternion : (4,) array
    u : (n_inputs,) array, optional
    mount : {"target", "chaser"}

    Returns
    -------
    B : (P, 3) array, T
    dB_dx : (P, 3, 12) array
        With respect to the linear deviation ``[δr (m), δv, δθ (rad, body), δω]`` (T/m,
        0, T/rad, 0).
    dB_du : (P, 3, n_inputs) array, T per input unit

    Notes
    -----
    Magnet i at ``p_i = r + R b_i`` with ``m_i = R μ_i``: ``δp_i = δr − [R b_i]ₓ φ``,
    ``δm_i = −[m_i]ₓ φ`` (``φ = R δθ``); its mobile image in superconductor k moves as
    ``S_k δp_i`` with ``S_k δm_i`` (eqs. 4–6, 15); frozen images are fixed (eqs. 7–9). The
    field of source s at ``ρ = P − p_s`` changes by ``∂B/∂b δm_s + ∂B/∂ρ δρ`` (eq. 1's
    Jacobians, :func:`~fpcontrol.plant.jacobians.pair_field_jacobians`). On the chaser,
    ``P = r + R c`` moves too and the reading is ``Rᵀ B``:
    ``δ(Rᵀ B) = Rᵀ δB + [Rᵀ B]ₓ δθ``.
    """
    from .jacobians import magnet_geometry, pair_field_jacobians, skew

    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    n_pts = pts.shape[0]
    M, K = interface.n_magnets, interface.n_superconductors
    nu = interface.n_inputs
    nc = 6 + nu
    R, arm, pos, mom, dmom_du = magnet_geometry(interface, position, quaternion, u)
    eye = np.eye(3)
    Jp = np.zeros((M, 3, nc))
    Jp[:, :, 0:3] = eye
    Jp[:, :, 3:6] = -skew(arm)
    Ja = np.zeros((M, 3, nc))
    Ja[:, :, 3:6] = -skew(mom)
    Ja[:, :, 6:] = dmom_du
    normals = np.array([s.normal for s in interface.superconductors])
    points_sc = np.array([s.point for s in interface.superconductors])
    S = eye[None] - 2.0 * normals[:, None, :] * normals[:, :, None]
    jj, kk = np.tile(np.arange(M), K), np.repeat(np.arange(K), M)
    d = np.einsum("sc,sc->s", pos[jj] - points_sc[kk], normals[kk])
    mpos = pos[jj] - 2.0 * d[:, None] * normals[kk]
    mmom = np.einsum("sij,sj->si", S[kk], mom[jj])
    Jmp = np.einsum("sij,sjk->sik", S[kk], Jp[jj])
    Jmm = np.einsum("sij,sjk->sik", S[kk], Ja[jj])
    fpos, fmom = interface.frozen_images
    src_p = np.concatenate([pos, fpos, mpos])
    src_m = np.concatenate([mom, fmom, mmom])
    J_sp = np.concatenate([Jp, np.zeros((K * M, 3, nc)), Jmp])
    J_sm = np.concatenate([Ja, np.zeros((K * M, 3, nc)), Jmm])
    if interface._n_coil_sources:  # coils and their net images: fixed, moments set by the inputs
        cpos, cmom, cJ = _coil_sources(interface, u, nc)
        src_p = np.concatenate([src_p, cpos])
        src_m = np.concatenate([src_m, cmom])
        J_sp = np.concatenate([J_sp, np.zeros_like(cJ)])
        J_sm = np.concatenate([J_sm, cJ])
    ns = src_p.shape[0]
    if mount == "target":
        P = pts
        JP = np.zeros((n_pts, 3, nc))
    else:
        c_arm = pts @ R.T
        P = np.asarray(position, dtype=float) + c_arm
        JP = np.zeros((n_pts, 3, nc))
        JP[:, :, 0:3] = eye
        JP[:, :, 3:6] = -skew(c_arm)
    ip, js = np.repeat(np.arange(n_pts), ns), np.tile(np.arange(ns), n_pts)
    rho = P[ip] - src_p[js]
    Bs, dBb, dBr = pair_field_jacobians(src_m[js], rho)
    dB = np.einsum("pij,pjk->pik", dBb, J_sm[js]) + np.einsum("pij,pjk->pik", dBr, JP[ip] - J_sp[js])
    B = Bs.reshape(n_pts, ns, 3).sum(axis=1)
    dB = dB.reshape(n_pts, ns, 3, nc).sum(axis=1)
    if mount == "chaser":
        dB = np.einsum("ji,pjk->pik", R, dB)
        B = B @ R  # Rᵀ B per point
        dB[:, :, 3:6] += np.einsum("pij,jk->pik", skew(B), R.T)  # [Rᵀ B]ₓ δθ, δθ = Rᵀ φ
    dB[:, :, 3:6] = dB[:, :, 3:6] @ R  # φ = R δθ
    out = np.zeros((n_pts, 3, 12))
    out[:, :, 0:3] = dB[:, :, 0:3]
    out[:, :, 6:9] = dB[:, :, 3:6]
    return B, out, dB[:, :, 6:]


def _coil_sources(interface, u, nc):
    """Coil sources of one pose (each coil, then its net images): positions (Q, 3), moments
    (Q, 3) at inputs ``u`` and the moments' Jacobian (Q, 3, nc), inputs in columns 6:."""
    Q = interface._n_coil_sources
    pos = np.stack([np.asarray(interface._coil_pair_pos[c])[:Q] for c in range(3)], axis=1)
    mom = np.stack([np.asarray(interface._coil_pair_base[c])[:Q] for c in range(3)], axis=1)
    unit = np.stack([np.asarray(interface._coil_pair_unit[c])[:Q] for c in range(3)], axis=1)
    src_coil = np.asarray(interface._coil_pair_coil[:Q])
    J = np.zeros((Q, 3, nc))
    uu = np.zeros(interface.n_inputs) if u is None else np.asarray(u, dtype=float).ravel()
    for ia, coil, scale in interface._coil_inputs:
        on = (src_coil == coil)[:, None]
        mom = mom + on * (scale * uu[ia]) * unit
        J[:, :, 6 + ia] += on * scale * unit
    return pos, mom, J


# ---------------------------------------------------------------------------- measurements
def _components(X, n):
    return tuple(X[..., i] for i in range(n))


def measure(sensor: Sensor, interface, X, U=None) -> np.ndarray:
    """Noise-free raw reading of ``sensor`` for states ``X``: one definition for the truth
    (a run's own model) and the estimator's prediction (its nominal model).

    Parameters
    ----------
    sensor : Sensor
    interface : Interface
        The model (a stacked batch when ``X`` holds one state per run of it).
    X : (n, 13) array
        States ``[r (m), v (m/s), q, ω (rad/s)]``.
    U : (n, n_inputs) array, optional
        Inputs in effect (N, N·m, A); the accelerometer and electromagnet fields need them.

    Returns
    -------
    (n, raw_size) array
        Pose: ``[r (m, target frame), q (xyzw)]``; gyro: ω (rad/s); accelerometer: specific
        force (m/s², body); Hall: field along the axis (T); magnetometer: field (T).
    """
    X = np.asarray(X, dtype=float)
    n = X.shape[0]
    kind = sensor.kind
    if kind == "pose":
        return X[:, [0, 1, 2, 6, 7, 8, 9]].copy()
    if kind == "gyro":
        return X[:, 10:13].copy()
    if kind == "states":
        raise ModelError(f"sensor {sensor.name!r}: an ideal 'states' selection is a set of linear "
                         "states, not a reading of the nonlinear state")
    nu = interface.n_inputs
    uc = None
    if nu:
        U = np.zeros((n, nu)) if U is None else np.asarray(U, dtype=float).reshape(n, nu)
        uc = _components(U, nu)
    r, q = _components(X[:, 0:3], 3), _components(X[:, 6:10], 4)
    if kind in ("hall", "magnetometer"):
        B = np.stack(np.broadcast_arrays(*field_at(interface, sensor.position[None], r, q, uc,
                                                    NUMPY, mount=sensor.mount)), axis=-1)[:, 0, :]
        return (B @ sensor.axis)[:, None] if kind == "hall" else B
    # accelerometer: every force but gravity over the mass, body axes
    F, _, _ = interface.terms(r, q, uc, NUMPY)
    F = np.stack(np.broadcast_arrays(*F), axis=-1)
    mass = np.asarray(interface.body.mass, dtype=float).reshape(-1, 1)
    ct = np.asarray(interface.translational_damping, dtype=float).reshape(-1, 1)
    Fin = F + interface.external_force - ct * X[:, 3:6]
    R = rotation_matrix(X[:, 6:10] / np.linalg.norm(X[:, 6:10], axis=1, keepdims=True))
    f = np.einsum("nji,nj->ni", R, Fin)
    if nu:
        Fb, _ = interface.input_allocation()
        f = f + U @ Fb.T
    return f / mass


def measure_many(sensors, interface, X, U=None) -> list:
    """:func:`measure` of several sensors at once; field sensors of one mount share one
    evaluation of the field (one pass over the sources for all their points).

    Parameters
    ----------
    sensors : sequence of Sensor
    interface : Interface
    X : (n, 13) array
    U : (n, n_inputs) array, optional

    Returns
    -------
    list of (n, raw_size) arrays, in the order of ``sensors``
    """
    X = np.asarray(X, dtype=float)
    out: list = [None] * len(sensors)
    groups: dict = {}
    for j, s in enumerate(sensors):
        if s.kind in ("hall", "magnetometer"):
            groups.setdefault(s.mount, []).append(j)
        else:
            out[j] = measure(s, interface, X, U)
    if groups:
        n = X.shape[0]
        nu = interface.n_inputs
        uc = None
        if nu:
            Uu = np.zeros((n, nu)) if U is None else np.asarray(U, dtype=float).reshape(n, nu)
            uc = _components(Uu, nu)
        r, q = _components(X[:, 0:3], 3), _components(X[:, 6:10], 4)
        for mount, idx in groups.items():
            pts = np.array([sensors[j].position for j in idx])
            B = np.stack(np.broadcast_arrays(*field_at(interface, pts, r, q, uc, NUMPY, mount=mount)),
                         axis=-1)  # (n, P, 3)
            for col, j in enumerate(idx):
                s = sensors[j]
                out[j] = (B[:, col] @ s.axis)[:, None] if s.kind == "hall" else B[:, col]
    return out


def residual(sensor: Sensor, y, predicted) -> np.ndarray:
    """Innovation ``y ⊖ ŷ`` in channel space ``(n, p)``: a difference, except the pose
    attitude, the body-axis rotation vector from the predicted to the measured quaternion.

    Parameters
    ----------
    sensor : Sensor
    y, predicted : (n, raw_size) arrays
    """
    if sensor.kind == "pose":
        return np.concatenate([y[:, 0:3] - predicted[:, 0:3], small_rotation(y[:, 3:7], predicted[:, 3:7])],
                              axis=1)
    return y - predicted


def measurement_jacobian(sensor: Sensor, interface, x, u=None):
    """Closed-form Jacobian of a reading at one state.

    Parameters
    ----------
    sensor : Sensor
    interface : Interface
    x : (13,) array
        The state linearized about.
    u : (n_inputs,) array, optional

    Returns
    -------
    H : (p, 12) array
        With respect to ``[δr, δv, δθ (body), δω]`` (the pose attitude row block is the
        identity on δθ: its residual is taken at the predicted attitude).
    D : (p, n_inputs) array
        With respect to the inputs.
    """
    x = np.asarray(x, dtype=float).reshape(13)
    nu = interface.n_inputs
    p = sensor.n_channels
    H = np.zeros((p, 12))
    D = np.zeros((p, nu))
    if sensor.kind == "pose":
        H[0:3, 0:3] = np.eye(3)
        H[3:6, 6:9] = np.eye(3)
    elif sensor.kind == "gyro":
        H[:, 9:12] = np.eye(3)
    elif sensor.kind == "states":
        H = np.eye(12)[[LINEAR_STATE_NAMES.index(s) for s in sensor.states]]
    elif sensor.kind in ("hall", "magnetometer"):
        _, dB, dBu = field_jacobian(interface, sensor.position[None], x[0:3], x[6:10], u, mount=sensor.mount)
        if sensor.kind == "hall":
            H = (sensor.axis @ dB[0])[None]
            D = (sensor.axis @ dBu[0])[None]
        else:
            H, D = dB[0], dBu[0]
    else:  # accelerometer
        from .jacobians import skew, wrench_jacobian

        uu = np.zeros(nu) if u is None else np.asarray(u, dtype=float)
        F, _, J = wrench_jacobian(interface, x[0:3], x[6:10], uu)
        R = rotation_matrix(x[6:10])
        m = interface.body.mass
        ct = interface.translational_damping
        Fin = F + interface.external_force - ct * x[3:6]
        H[:, 0:3] = R.T @ J[0:3, 0:3] / m
        H[:, 3:6] = -ct * R.T / m
        H[:, 6:9] = R.T @ J[0:3, 3:6] / m + skew(R.T @ Fin / m)
        Fb, _ = interface.input_allocation()
        D = (R.T @ J[0:3, 6:] + Fb) / m
    return H, D


def linear_outputs(suite: SensorSuite, interface, equilibrium):
    """``C`` (p×12), ``D`` (p×n_inputs), output names and units of a suite about an
    equilibrium (the measurement Jacobians there).

    Parameters
    ----------
    suite : SensorSuite
    interface : Interface
    equilibrium : Equilibrium
    """
    x = np.concatenate([equilibrium.position, np.zeros(3), equilibrium.quaternion, np.zeros(3)])
    Cs, Ds = [], []
    for s in suite:
        H, D = measurement_jacobian(s, interface, x, equilibrium.inputs)
        Cs.append(H)
        Ds.append(D)
    nu = interface.n_inputs
    C = np.vstack(Cs) if Cs else np.zeros((0, 12))
    D = np.vstack(Ds) if Ds else np.zeros((0, nu))
    return C, D, suite.output_names, suite.output_units


def check_placement(sensor: Sensor, interface, *, where: str = "design") -> None:
    """Refuse a field sensor inside a magnet or behind a superconductor surface.

    A target-mounted probe must lie in front of every superconductor plane (the image model
    describes the field there only) and outside every magnet body at the field-cooling pose;
    a chaser-mounted one the same at the field-cooling pose.

    Parameters
    ----------
    sensor : Sensor
    interface : Interface
    where : str
        Prefix of the message: file and table.

    Raises
    ------
    DesignError
        Naming the sensor, the key and the magnet or superconductor.
    """
    if sensor.kind not in ("hall", "magnetometer"):
        return
    R = rotation_matrix(interface.fc_quaternion)
    P = sensor.position if sensor.mount == "target" else interface.fc_position + R @ sensor.position
    for s in interface.superconductors:
        gap = float((P - s.point) @ s.normal)
        if gap <= 0.0:
            raise DesignError(
                f"{where} position_m = {sensor.position.tolist()} puts sensor {sensor.name!r} "
                f"{-gap * 1e3:.3g} mm inside superconductor {s.name!r}: a field sensor must be in "
                "front of every surface (the image model describes the field there only)")
    pos, _ = interface.magnet_states(interface.fc_position, interface.fc_quaternion)
    for m, p in zip(interface.magnets, pos, strict=True):
        dist = float(np.linalg.norm(P - p))
        lim = m.radius if m.radius > 0 else MIN_PROBE_DISTANCE_M
        if dist <= lim:
            raise DesignError(
                f"{where} position_m = {sensor.position.tolist()} puts sensor {sensor.name!r} "
                f"{dist * 1e3:.3g} mm from the centre of magnet {m.name!r}, inside it (radius "
                f"{lim * 1e3:.3g} mm at the field-cooling pose)")


# ---------------------------------------------------------------------------- simulation
@dataclass(frozen=True)
class Delivery:
    """Measurements of one sensor delivered at a sample.

    Attributes
    ----------
    sensor : int
        Index in the suite.
    captured : int
        Sample at which the measurement was taken (``delivered − latency``).
    values : (n, raw_size) array
        Raw readings per run (see :func:`measure`).
    valid : (n,) bool array
        False where the measurement was lost (dropout, outage).
    """

    sensor: int
    captured: int
    values: np.ndarray
    valid: np.ndarray


def _uniform(z):
    """Standard normal draws mapped to uniform ones on (0, 1) (the normal CDF)."""
    from scipy.special import ndtr

    return ndtr(z)


def _quantize(v, q):
    return np.where(q > 0, np.round(v / np.where(q > 0, q, 1.0)) * q, v)


class SensorSimulator:
    """The sensors of a batch of runs: schedule, latency, noise, bias, quantization, losses.

    Parameters
    ----------
    suite : SensorSuite
    sample_time : float, s
        The control period the schedule counts in.
    rngs : sequence of numpy Generator
        One per run (its sensor stream).
    draw_biases : bool
        Draw each run's turn-on biases from ``N(0, bias_std²)`` (Monte Carlo); zero
        otherwise (the nominal run).

    Notes
    -----
    A measurement captured at sample k reads the true state at ``t_k`` (and the input held
    over the interval before it) and is delivered at ``k + latency_samples``. Its noise is
    white Gaussian per channel; the pose attitude noise and bias are body-axis rotation
    vectors composed onto the true attitude. Biases follow their random walk between
    captures. Quantization rounds each channel (the pose attitude as a rotation vector in
    the target frame). A dropout loses a measurement per run with probability ``dropout``;
    an outage loses every run's.
    """

    def __init__(self, suite: SensorSuite, sample_time: float, rngs, *, draw_biases: bool = False):
        self.suite = suite
        self.dt = float(sample_time)
        self.rngs = list(rngs)
        self.draw_biases = bool(draw_biases)
        self.reset()

    def reset(self) -> None:
        n = len(self.rngs)
        self.bias = []
        for s in self.suite:
            if self.draw_biases and np.any(s.bias_std > 0):
                self.bias.append(np.stack([g.standard_normal(s.n_channels) for g in self.rngs]) * s.bias_std)
            else:
                self.bias.append(np.zeros((n, s.n_channels)))
        self.queue: list[Delivery] = []

    def sample(self, k: int, X, U_prev, interface) -> list[Delivery]:
        """Capture at sample ``k`` and return what is delivered at ``k``.

        Parameters
        ----------
        k : int
        X : (n, 13) array
            True states.
        U_prev : (n, n_inputs) array
            Inputs held over the interval ending at ``t_k`` (absolute, input units).
        interface : Interface
            The true (stacked) model of the runs.
        """
        n = X.shape[0]
        due = [i for i, s in enumerate(self.suite) if not k % s.period_samples]
        due_now = [i for i in due if self.suite[i].available(k, self.dt)]
        truth = dict(zip(due_now, measure_many([self.suite[i] for i in due_now], interface, X, U_prev),
                         strict=True))
        widths = [self.suite[i].n_channels for i in due]
        z = np.stack([g.standard_normal(2 * sum(widths) + len(due)) for g in self.rngs]) if due else None
        off = 0
        for j, i in enumerate(due):
            s = self.suite[i]
            p = s.n_channels
            walk, noise = z[:, off:off + p], z[:, off + p:off + 2 * p]
            off += 2 * p
            if np.any(s.bias_walk > 0) and k > 0:
                self.bias[i] = self.bias[i] + walk * (s.bias_walk * math.sqrt(s.period_samples * self.dt))
            if not s.available(k, self.dt):
                continue
            true = truth[i]
            # a uniform draw from the same normal stream: Phi(z) of the sample's last entry
            lost = (_uniform(z[:, 2 * sum(widths) + j]) < s.dropout) if s.dropout > 0 else np.zeros(n, bool)
            e = self.bias[i] + noise * s.noise_std
            if s.kind == "pose":
                r = _quantize(true[:, 0:3] + e[:, 0:3], s.quantization[0:3])
                q = compose_rotation_vector(true[:, 3:7], e[:, 3:6])
                if np.any(s.quantization[3:6] > 0):
                    q = rotvec_to_quaternion(_quantize(quaternion_to_rotvec(q), s.quantization[3:6]))
                y = np.concatenate([r, q], axis=1)
            else:
                y = _quantize(true + e, s.quantization)
            self.queue.append(Delivery(i, k, y, ~lost))
        out = [d for d in self.queue if d.captured + self.suite[d.sensor].latency_samples == k]
        self.queue = [d for d in self.queue if d.captured + self.suite[d.sensor].latency_samples > k]
        return out

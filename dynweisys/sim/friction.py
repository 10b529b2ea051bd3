"""Plant friction: LuGre seal friction with pressure-dependent levels, and bearing friction.

"The real loader"'s friction (DESIGN §6) is richer than the estimator's steady-state,
pressure-based model (eq. 4.11): a LuGre model (eqs. 2.37–2.39) whose Coulomb level follows the
seal loads (eqs. 4.7, 4.8, at the magnitudes of the thesis fit eq. 4.10), with a Stribeck hump
(eq. 2.35 shape), a viscous term, pre-sliding (bristle stiffness σ0), an asymmetric rod seal, a
stiction level that grows with dwell time at standstill (settling, A.6), and Coulomb bearing
friction at the joints (A.9, eq. A.28).

Sign convention: every friction force or torque returned here has the sign of the velocity (it
*opposes* the motion); the mechanics subtracts it, ``F = p_A A_A − p_B A_B − F_friction``
(eq. 4.1).

API summary
-----------
``stribeck_level(v, f_coulomb, f_stiction, stribeck_velocity, exponent)``
    |F_ss| without the viscous term: F_C + (F_S − F_C) exp(−|v/v_s|^δ) [N].
``stribeck_friction(v, f_coulomb, f_stiction, stribeck_velocity, exponent, viscous)``
    Static Stribeck curve, eq. 2.35 = LuGre steady state eq. 2.41 [N].
``lugre_step(z, v, dt, level, sigma0, sigma1, viscous, damping_velocity)``
    Exact discrete LuGre update for a step with constant velocity → (z_new, force).
``seal_loads(p_a, p_b, area_seal_piston, area_seal_rod)``
    (F_sealPiston, F_sealRod) [N], eq. 4.7 and 4.1.2.2 (higher pressure on the piston seal).
``SealFrictionParams``, ``SealFrictionState``, ``SealFriction(params, area_seal_piston, area_seal_rod)``
    ``initial_state(n)``, ``coulomb_level(p_a, p_b, v)``, ``stiction_level(...)``,
    ``steady_state_force(v, p_a, p_b)``, ``step(state, dt, velocity, p_a, p_b)`` → force (n_cyl,).
``bearing_friction_torque(normal_force, angular_velocity, mu, diameter, smoothing_rate)``
    Smoothed Coulomb torque μ |F_N| D/2 tanh(ω/ω_s) [N m] (eq. A.28).
``BearingFrictionParams``, ``BearingFriction``
    The same bearing law with LuGre pre-sliding (holds at standstill), stateful.
``THESIS_FRICTION_FIT``
    The coefficients of eq. 4.10.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "THESIS_FRICTION_FIT",
    "BEARING_FRICTION_COEFFICIENT",
    "BEARING_DIAMETER",
    "stribeck_level",
    "stribeck_friction",
    "lugre_step",
    "seal_loads",
    "SealFrictionParams",
    "SealFrictionState",
    "SealFriction",
    "bearing_friction_torque",
    "BearingFrictionParams",
    "BearingFriction",
]

#: Thesis eq. 4.10: F_friction = 0.12 F_sealPiston + 0.07 F_sealRod + 700 N (plane fit to the
#: measured friction of the boom and bucket cylinders of the reference loader, fig. 4.11).
THESIS_FRICTION_FIT = {"k_piston": 0.12, "k_rod": 0.07, "preload": 700.0}
#: Thesis A.9: Coulomb coefficient of the grease-lubricated slide bearings (pendulum test at J2).
BEARING_FRICTION_COEFFICIENT = 0.105
#: Thesis A.9: bearing (pin) diameter D [m] at J2, "valid for the other bearings".
BEARING_DIAMETER = 0.035


def stribeck_level(v, f_coulomb, f_stiction, stribeck_velocity, exponent=2.0):
    """Magnitude of the steady friction without the viscous part [N] (eq. 2.35, 2.39).

    Parameters
    ----------
    v : float or ndarray
        Sliding velocity ẋ [m/s] (or [rad/s]).
    f_coulomb, f_stiction : float or ndarray
        F_C and F_S [N] (or [N m]).
    stribeck_velocity : float
        ẋ_stribeck [m/s].
    exponent : float
        δ [-] (2: Armstrong-Hélouvry's Gaussian model).

    Returns
    -------
    float or ndarray
        F_C + (F_S − F_C) exp(−|ẋ/ẋ_stribeck|^δ) [N]; σ0 g(ẋ) of eq. 2.39.
    """
    v = np.asarray(v, dtype=float)
    return f_coulomb + (np.asarray(f_stiction) - f_coulomb) * np.exp(-np.abs(v / stribeck_velocity) ** exponent)


def stribeck_friction(v, f_coulomb, f_stiction, stribeck_velocity, exponent=2.0, viscous=0.0):
    """Static Stribeck friction curve, eq. 2.35 (= LuGre steady state, eq. 2.41) [N].

    ``sign(ẋ) (F_C + (F_S − F_C) exp(−|ẋ/ẋ_s|^δ)) + B ẋ``; zero at ẋ = 0.
    """
    v = np.asarray(v, dtype=float)
    return np.sign(v) * stribeck_level(v, f_coulomb, f_stiction, stribeck_velocity, exponent) + viscous * v


def lugre_step(z, v, dt, level, sigma0, sigma1=0.0, viscous=0.0, damping_velocity=np.inf):
    """One exact LuGre step for a velocity held constant over ``dt`` (eqs. 2.37–2.39).

    Parameters
    ----------
    z : ndarray
        Bristle deflection at the start of the step [m].
    v : ndarray
        Sliding velocity ẋ over the step [m/s].
    dt : float
        Step [s].
    level : ndarray
        σ0 g(ẋ) = F_C + (F_S − F_C) exp(−|ẋ/ẋ_s|^δ) [N] (:func:`stribeck_level`), > 0.
    sigma0 : float or ndarray
        Bristle stiffness σ0 [N/m].
    sigma1 : float or ndarray
        Micro-damping σ1 [N s/m].
    viscous : float or ndarray
        Viscous coefficient B [N s/m].
    damping_velocity : float
        σ1 is faded as σ1 exp(−(ẋ/ẋ_d)²) (Olsson's passivity fix; ``inf``: constant).

    Returns
    -------
    z_new : ndarray
        Deflection at the end of the step [m].
    force : ndarray
        Friction force σ0 z_new + σ1 ż + B ẋ with ż = (z_new − z)/dt [N].

    Notes
    -----
    With ẋ constant, eq. 2.38 is linear in z: ż = ẋ − a z, a = |ẋ|/g(ẋ). Its exact solution
    ``z⁺ = z e^{−a dt} + sign(ẋ) g (1 − e^{−a dt})`` is unconditionally stable, never overshoots
    the steady state z_ss = sign(ẋ) g (eq. 2.40) and needs no division by ẋ (at ẋ = 0, z⁺ = z).
    """
    z = np.asarray(z, dtype=float)
    v = np.asarray(v, dtype=float)
    g = np.asarray(level, dtype=float) / sigma0
    decay = np.exp(-np.abs(v) * dt / g)
    z_new = z * decay + np.sign(v) * g * (1.0 - decay)
    zdot = (z_new - z) / dt
    s1 = sigma1 * np.exp(-((v / damping_velocity) ** 2)) if damping_velocity != np.inf else sigma1
    return z_new, sigma0 * z_new + s1 * zdot + viscous * v


def seal_loads(p_a, p_b, area_seal_piston, area_seal_rod):
    """Seal loads (F_sealPiston, F_sealRod) [N] (eq. 4.7, thesis 4.1.2.2).

    Parameters
    ----------
    p_a, p_b : float or ndarray
        Chamber pressures [Pa] (negative gauge values count as 0).
    area_seal_piston, area_seal_rod : float or ndarray
        Seal areas [m²] (``CylinderSpec.area_seal_piston``/``area_seal_rod``).

    Notes
    -----
    The symmetric piston seal is loaded by the higher of the two pressures (fig. 4.10); the rod
    seal by the rod-side pressure: F_sealRod = p_B π/4 (D_seal² − D_rod²) (eq. 4.7).
    """
    pa = np.maximum(np.asarray(p_a, dtype=float), 0.0)
    pb = np.maximum(np.asarray(p_b, dtype=float), 0.0)
    return np.maximum(pa, pb) * area_seal_piston, pb * area_seal_rod


@dataclass(frozen=True)
class SealFrictionParams:
    """Parameters of the plant's cylinder seal friction (per cylinder).

    Parameters
    ----------
    k_piston, k_rod, preload : float
        Coulomb level F_C = k_piston F_sealPiston + k_rod F_sealRod + preload (eq. 4.8) [-, -, N];
        defaults: the thesis fit eq. 4.10.
    scale : float
        Multiplies all levels (manufacturing spread, wear) [-].
    stiction_ratio : float
        F_S / F_C at zero dwell time [-] (the thesis found stiction small except after standstill).
    stribeck_velocity : float
        ẋ_stribeck [m/s] (front loader cylinders run at 0.010–0.110 m/s, 2.9.2).
    stribeck_exponent : float
        δ [-].
    viscous : float
        B [N s/m].
    bristle_stiffness : float
        σ0 [N/m]: pre-sliding displacement F_C/σ0 of tens of micrometres.
    bristle_damping : float
        σ1 [N s/m]. The plant applies the friction force explicitly (computed from the
        previous step's velocity), so σ1 acts like an explicit damper on the stroke and is
        stable only while σ1 dt < 2 m_eff. At σ1 = 1e5 and dt = 1 ms the bucket stroke of the
        empty loader, or of any loader with ``elastic_deflection`` (light compliant-hinge
        bodies), chattered with a period of two steps (±0.017 m/s stroke rate, ±600 N friction,
        ±6 m/s² at the tool-carrier IMU S4, aliased by the 2-step true-signal buffer into a
        slowly varying S4 offset and up to 16° of φ_4 error in the position detection). 1e3
        removes it (checked down to the empty loader); the thesis gives no value (it fits only
        the steady-state level, 4.1.2.2), and σ1 does not act in steady sliding.
    damping_velocity : float
        ẋ_d for fading σ1 [m/s].
    rod_asymmetry : float
        a ∈ (−1, 1): the rod-seal coefficient is k_rod (1 + a) when extending (rod moving out)
        and k_rod (1 − a) when retracting (4.1.2.2: the rod seal is built asymmetrically).
    direction_velocity : float
        Velocity over which the rod-seal level blends between the two directions (tanh) [m/s].
    settle_gain : float
        Relative stiction increase after a long standstill [-] (A.6 settling): F_S is multiplied
        by 1 + settle_gain (1 − exp(−t_dwell/settle_time)).
    settle_time : float
        Time constant of the settling [s].
    dwell_velocity : float
        Below this speed the seal counts as standing still and the dwell time grows [m/s].
    reset_distance : float
        Sliding distance over which the dwell time is forgotten (exp(−|Δx|/reset_distance)) [m];
        a few pre-sliding lengths, so that the settled stiction is felt at breakaway.
    """

    k_piston: float = THESIS_FRICTION_FIT["k_piston"]
    k_rod: float = THESIS_FRICTION_FIT["k_rod"]
    preload: float = THESIS_FRICTION_FIT["preload"]
    scale: float = 1.0
    stiction_ratio: float = 1.15
    stribeck_velocity: float = 0.005
    stribeck_exponent: float = 2.0
    viscous: float = 2000.0
    bristle_stiffness: float = 4.0e7
    bristle_damping: float = 1.0e3
    damping_velocity: float = 0.005
    rod_asymmetry: float = 0.0
    direction_velocity: float = 1.0e-3
    settle_gain: float = 0.0
    settle_time: float = 30.0
    dwell_velocity: float = 1.0e-4
    reset_distance: float = 2.0e-3


@dataclass
class SealFrictionState:
    """Mutable state of the seal friction of n cylinders.

    Attributes
    ----------
    z : ndarray (n_cyl,)
        LuGre bristle deflection [m].
    dwell : ndarray (n_cyl,)
        Time the seal has been standing still [s].
    force : ndarray (n_cyl,)
        Friction force of the last step [N].
    """

    z: np.ndarray
    dwell: np.ndarray
    force: np.ndarray = field(default_factory=lambda: np.zeros(0))


class SealFriction:
    """LuGre seal friction with pressure-dependent levels for the cylinders of one function.

    Parameters
    ----------
    params : SealFrictionParams
    area_seal_piston, area_seal_rod : array_like (n_cyl,)
        Seal areas [m²] (from :class:`dynweisys.machine.CylinderSpec`).

    Examples
    --------
    Steady sliding at 5 cm/s on the reference loader's boom cylinder at 80 bar / 5 bar:

    >>> import numpy as np
    >>> fr = SealFriction(SealFrictionParams(), [2.199e-3], [7.069e-4])
    >>> st = fr.initial_state(1)
    >>> for _ in range(200):
    ...     f = fr.step(st, 1e-3, [0.05], [80e5], [5e5])
    >>> round(float(f[0]))  # 0.12·80e5·2.199e-3 + 0.07·5e5·7.069e-4 + 700 + 2000·0.05
    2936
    """

    def __init__(self, params: SealFrictionParams, area_seal_piston, area_seal_rod):
        self.params = params
        self.area_seal_piston = np.atleast_1d(np.asarray(area_seal_piston, dtype=float))
        self.area_seal_rod = np.atleast_1d(np.asarray(area_seal_rod, dtype=float))
        if self.area_seal_piston.shape != self.area_seal_rod.shape:
            raise ValueError("area_seal_piston and area_seal_rod need the same shape")

    @classmethod
    def from_cylinders(cls, cylinders, params: SealFrictionParams | None = None) -> SealFriction:
        """From :class:`dynweisys.machine.CylinderSpec` objects."""
        return cls(params or SealFrictionParams(), [c.area_seal_piston for c in cylinders],
                   [c.area_seal_rod for c in cylinders])

    def initial_state(self, n: int | None = None) -> SealFrictionState:
        """Relaxed bristles, no dwell time."""
        n = self.area_seal_piston.size if n is None else n
        return SealFrictionState(z=np.zeros(n), dwell=np.zeros(n), force=np.zeros(n))

    def coulomb_level(self, p_a, p_b, v):
        """F_C [N] per cylinder from the seal loads (eq. 4.8) with the rod-seal asymmetry."""
        P = self.params
        f_sp, f_sr = seal_loads(p_a, p_b, self.area_seal_piston, self.area_seal_rod)
        if P.rod_asymmetry == 0.0:
            k_rod = P.k_rod
        else:
            k_rod = P.k_rod * (1.0 + P.rod_asymmetry * np.tanh(np.asarray(v, dtype=float) / P.direction_velocity))
        return P.scale * (P.k_piston * f_sp + k_rod * f_sr + P.preload)

    def stiction_level(self, p_a, p_b, v, dwell=0.0):
        """F_S [N] per cylinder: stiction_ratio F_C, raised by settling after ``dwell`` s (A.6)."""
        P = self.params
        settle = 1.0 + P.settle_gain * (1.0 - np.exp(-np.asarray(dwell, dtype=float) / P.settle_time))
        return P.stiction_ratio * settle * self.coulomb_level(p_a, p_b, v)

    def steady_state_force(self, v, p_a, p_b):
        """Static friction curve at constant velocity and pressures [N] (eq. 2.41)."""
        P = self.params
        return stribeck_friction(v, self.coulomb_level(p_a, p_b, v), self.stiction_level(p_a, p_b, v),
                                 P.stribeck_velocity, P.stribeck_exponent, P.viscous)

    def step(self, state: SealFrictionState, dt: float, velocity, p_a, p_b) -> np.ndarray:
        """Advance the bristles over ``dt`` and return the friction force per cylinder [N].

        Parameters
        ----------
        state : SealFrictionState
            Updated in place (``z``, ``dwell``, ``force``).
        dt : float
            Step [s].
        velocity : array_like (n_cyl,)
            Cylinder speed ṡ over the step [m/s] (> 0 extending).
        p_a, p_b : float or array_like (n_cyl,)
            Chamber pressures [Pa] (seal loads, eq. 4.7).

        Returns
        -------
        ndarray (n_cyl,)
            F_friction (sign of ṡ, opposing the motion) [N].
        """
        P = self.params
        v = np.asarray(velocity, dtype=float)
        if v.shape != state.z.shape:
            v = np.broadcast_to(v, state.z.shape)
        av = np.abs(v)
        dwell = np.where(av < P.dwell_velocity, state.dwell + dt, state.dwell)
        state.dwell = dwell * np.exp(-av * (dt / P.reset_distance))
        f_c = self.coulomb_level(p_a, p_b, v)
        # F_S = stiction_ratio (1 + settling) F_C (as :meth:`stiction_level`), Stribeck blend
        ratio = P.stiction_ratio * (1.0 + P.settle_gain * (1.0 - np.exp(-state.dwell / P.settle_time)))
        level = f_c * (1.0 + (ratio - 1.0) * np.exp(-((av / P.stribeck_velocity) ** P.stribeck_exponent)))
        state.z, force = lugre_step(state.z, v, dt, level, P.bristle_stiffness, P.bristle_damping,
                                    P.viscous, P.damping_velocity)
        state.force = force
        return force


def bearing_friction_torque(normal_force, angular_velocity, mu: float = BEARING_FRICTION_COEFFICIENT,
                            diameter: float = BEARING_DIAMETER, smoothing_rate: float = 1.0e-3):
    """Coulomb bearing friction torque, TQ = μ |F_N| D/2, smoothed with tanh (eq. A.27, A.28).

    Parameters
    ----------
    normal_force : float or ndarray
        Bearing load |F_normal| [N] (magnitude of the joint reaction in the bearing plane).
    angular_velocity : float or ndarray
        Relative rate of the joint ω [rad/s].
    mu : float
        μ_bearing [-] (A.9: 0.105).
    diameter : float
        Bearing diameter D [m] (A.9: 0.035).
    smoothing_rate : float
        ω_s of ``tanh(ω/ω_s)`` [rad/s] (eq. 2.36's regularisation of sign).

    Returns
    -------
    float or ndarray
        Torque with the sign of ω [N m].
    """
    w = np.asarray(angular_velocity, dtype=float)
    return mu * np.abs(normal_force) * 0.5 * diameter * np.tanh(w / smoothing_rate)


@dataclass(frozen=True)
class BearingFrictionParams:
    """Bearing friction with pre-sliding (A.9 Coulomb law, no stiction, LuGre-regularised).

    Parameters
    ----------
    mu : float
        μ_bearing [-].
    diameter : float
        D [m].
    scale : float
        Multiplier on μ [-].
    bristle_stiffness : float
        Rotational σ0 [N m/rad] (pre-sliding angle TQ/σ0 ≈ 1e-4 rad at a 40 N m level).
    bristle_damping : float
        Rotational σ1 [N m s/rad] (2e2: at 2e3 the explicit coupling made the bucket linkage
        chatter at dt = 1 ms; :class:`~dynweisys.sim.plant.Plant` caps it there).
    min_level : float
        Floor of the level [N m] (keeps g > 0 when the bearing is unloaded).
    """

    mu: float = BEARING_FRICTION_COEFFICIENT
    diameter: float = BEARING_DIAMETER
    scale: float = 1.0
    bristle_stiffness: float = 4.0e5
    bristle_damping: float = 2.0e2
    min_level: float = 1.0e-3


class BearingFriction:
    """Stateful bearing friction of k joints: LuGre with level μ |F_N| D/2 (eq. A.28).

    ``initial_state(k)`` → ``SealFrictionState`` (z in rad); ``step(state, dt, angular_velocity,
    normal_force)`` → torque [N m] with the sign of ω. In steady rotation it equals
    :func:`bearing_friction_torque` without smoothing.
    """

    def __init__(self, params: BearingFrictionParams | None = None):
        self.params = params or BearingFrictionParams()

    def initial_state(self, n: int = 1) -> SealFrictionState:
        return SealFrictionState(z=np.zeros(n), dwell=np.zeros(n), force=np.zeros(n))

    def level(self, normal_force):
        """Coulomb torque level μ |F_N| D/2 [N m]."""
        P = self.params
        return np.maximum(P.scale * P.mu * np.abs(np.asarray(normal_force, dtype=float)) * 0.5 * P.diameter,
                          P.min_level)

    def step(self, state: SealFrictionState, dt: float, angular_velocity, normal_force) -> np.ndarray:
        """Advance and return the friction torque per joint [N m] (sign of ω)."""
        P = self.params
        w = np.broadcast_to(np.asarray(angular_velocity, dtype=float), state.z.shape)
        state.z, tq = lugre_step(state.z, w, dt, self.level(normal_force), P.bristle_stiffness,
                                 P.bristle_damping, 0.0)
        state.force = tq
        return tq

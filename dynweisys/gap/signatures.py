"""Signatures of unmodelled effects: how each one shows in the payload torque residual.

Every effect of the registry (DESIGN §7, :mod:`dynweisys.effects`) is a diagnosis candidate. Its
*signature* is a small set of regressor columns computed from a :class:`ResidualTable` (never from
the residual itself, nor from measured quantities that contain it in a form that a combination
of columns could undo): the effect's contribution to the difference-torque residual
``r_diff = ΔTQ1 − ΔTQ2 − m·D`` [N m] is modelled as ``X(params) @ beta`` with unknown coefficients
``beta`` and, for some effects, a non-linear parameter chosen from a small grid (a Stribeck
velocity, a settling time constant, a pendulum length). Dividing by the denominator D gives the
contribution to the payload error [kg].

The *correction* of an effect is the same signature with fitted coefficients: subtracted from
TQ1_meas − TQ2_meas (or, divided by D, from the payload), see :class:`Correction`.

Notation in the column formulas: ``th(v) = tanh(v / v_eps)``; ``L_fn = lever_j1[fn] −
lever_j2[fn]`` the difference-torque lever of function ``fn`` [m] (1 when the table has no
levers: the coefficient then absorbs a constant lever); ``F_p``, ``F_r`` the piston and rod seal
loads (eq. 4.7, 4.8) [N]; ``φ_g = φ_BM + tilt``; ``m`` the table's :attr:`ResidualTable.load`
(the known test weight in the diagnosis, the estimate at weighing time) [kg]; ``g`` standard
gravity.

========================  ===================================================================
effect                    columns (contribution to r_diff)
========================  ===================================================================
seal_friction             per fn: th(v)·F_p·L, th(v)·F_r·L, th(v)·L (eq. 4.10/4.11 error)
stribeck                  per fn: th(v)·exp(−(v/v_s)²)·F_p·L, …·F_r·L (without seal loads …·L), v_s
                          in a grid
asymmetric_rod_seal       per fn: [v>0]·th(v)·F_r·L (rod seal stronger in one direction)
line_pressure_drop        per fn: v·L, v|v|·L (flow A·v through a throttle, A.19–A.26)
imu_bias                  per angle θ: cos θ_s·(∂N/∂θ − m·∂D/∂θ), sin θ_s·(…) with θ_s the pitch of
                          the IMU behind it (an accelerometer offset turns its inclination by
                          ≈ b/g, depending on the pitch); without sensitivities 1, m
imu_scale                 TQ1_model − TQ2_model + m·D (gravity magnitude error); with
                          sensitivities also, per moving IMU (S3, S4), sin 2θ_s·(∂N/∂θ −
                          m·∂D/∂θ) per angle it enters (x/z scales), and per IMU its gyro rate
                          × (∂N/∂q̇ − m·∂D/∂q̇) per joint rate it enters (gyro scale)
imu_misalignment          per angle θ ∈ (φ_BM, φ_4, gravity direction): ∂N/∂θ − m·∂D/∂θ from the
                          estimator's model (:attr:`ResidualTable.sensitivity`); without
                          them the quadrature of the model torque, m·(quadrature of D)
sensor_time_lag           Σ_fn L·dF_fn/dt (F the cylinder force, smoothed; coefficient = lag)
extra_boom_mass           f_J1,z, f_J1,x, ω̇_boom: the specific force at J1 in K3 and the boom's angular
                          acceleration (the estimator's boom motion; without it gravity alone,
                          g·cos φ_g, −g·sin φ_g): a part on the boom adds h × f + I·ω̇ at J1 only
inertia_error             f_J1,z, f_J1,x, ω̇_boom, D: the boom's first moment and inertia (eq. 4.48)
                          and the mass of the parts behind J2 (weighed as payload, eq. 4.42);
                          without the boom motion φ̈_BM (J1), φ̈_BM + φ̈_4 (J2)
hose_forces               1, φ_BM, φ_4: joint springs at J1 and J2 (4.5.2.3)
oil_mass                  TQ1_oil − TQ2_oil: the torques the cylinders' oil needs per unit
                          density, from the estimator's model (:attr:`ResidualTable.oil_torque_j1`;
                          coefficient = density [kg/m³]); without them per fn: s·g·cos φ_g,
                          s·g·sin φ_g
elastic_deflection        m·cos φ_BM, m·sin φ_BM
swinging_payload          the hinge force a hanging load adds, ΔF = m·l·(θ̇²·n − θ̈·t), in boom axes
                          K3 (x, z): θ a pendulum (ω = √(g/l), l and ζ in a grid) following the
                          direction of the specific force f_L; without f_L the pendulum response
                          to φ̈_BM
standstill_settling       per fn: exp(−t_since_stop/τ)·sign(last move)·L at standstill, τ in a grid
bearing_friction          tanh(φ̇_BM/ω_eps)·|TQ1_meas|, tanh(φ̇_4/ω_eps)·|TQ2_meas|
pressure_sensor_errors    per fn: L (offset), [at floor]·L per pressure channel that reads its
                          range floor (the offset does not show there); TQ_model diff + m·D
                          (gain of the measured torque)
oil_temperature           per fn: v·L, th(v)·L (viscosity shifts viscous and Coulomb levels)
========================  ===================================================================

Coefficients with a physical range are fitted within it (:attr:`Signature.coef_bound`, bounded
least squares): the IMU scale errors within ±:data:`IMU_SCALE_BOUND`, the seal friction's
coefficients of the seal loads within ±:data:`SEAL_MU_BOUND`, the oil density within
±:data:`OIL_DENSITY_BOUND`.

``imu_noise`` has no signature (noise has no deterministic shape: the diagnosis must blame
nothing for it).

The *quadrature* of a column c ≈ a·cos φ_g + b·sin φ_g is −a·sin φ_g + b·cos φ_g (a and b fitted
to the column over the table): the change of a gravity torque when the gravity direction seen by
the IMU turns by a small angle.

Hooking into the registry
-------------------------
``SIGNATURES[name]`` is the ``signature`` slot of ``EFFECTS[name]`` (a :class:`Signature`: call
``sig.columns(table, **params)``) and ``CORRECTIONS[name]`` the ``correction`` slot (a function
``(table, coefficients, **params) -> torque [N m]`` to subtract from TQ1_meas − TQ2_meas).

Examples
--------
>>> sorted(SIGNATURES)[:3]
['asymmetric_rod_seal', 'bearing_friction', 'elastic_deflection']
>>> SIGNATURES["stribeck"].grid[0]
{'v_s': 0.005}
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import signal

from ..hydraulics import range_floor
from .residuals import GRAVITY, ResidualTable, lowpass, per_recording, time_derivative

__all__ = [
    "Signature",
    "SIGNATURES",
    "CORRECTIONS",
    "CorrectionTerm",
    "Correction",
    "signature_columns",
    "grid_columns",
    "registry_signature",
    "registry_correction",
    "register_all",
]

#: Velocity scale of the tanh sign approximation for stroke velocities [m/s] (cf. eq. 4.11).
V_EPS = 0.005
#: Velocity below which a cylinder counts as standing [m/s].
V_STILL = 0.003
#: Angular-rate scale of the tanh sign approximation at the joints [rad/s].
W_EPS = 0.01
#: Largest change of a seal friction coefficient (of F_sealPiston, F_sealRod; eq. 4.10 has 0.12
#: and 0.07) the diagnosis fits: polymer seals on steel do not reach 0.5.
SEAL_MU_BOUND = 0.5
#: Largest IMU scale error the diagnosis fits (accelerometer and gyro, fraction): a datasheet
#: bound, above the ≈4 % deviation from gravity the thesis saw at standstill (3.6).
IMU_SCALE_BOUND = 0.1
#: Largest oil density the diagnosis fits [kg/m³]: mineral oils ≈ 870, water-glycol fluids
#: ≈ 1 050–1 080.
OIL_DENSITY_BOUND = 1100.0


@dataclass(frozen=True)
class Signature:
    """A diagnosis candidate: regressor columns of one effect.

    Attributes
    ----------
    name : str
        Effect name (registry key).
    columns : callable
        ``columns(table, **params) -> (X, names)``: X ndarray (n, k), the contribution to
        r_diff [N m] per unit coefficient; names the k column names.
    grid : tuple of dict
        Values of the non-linear parameters to try (``({},)`` if none).
    description : str
        One line for the report.
    separated_by : str
        The recording that tells this effect apart from the ones it is confused with (said
        when the diagnosis cannot tell them apart on the data it was given).
    batch : callable, optional
        ``batch(table, grid) -> [(X, names), …]``: the columns for every grid entry at once,
        the same as ``columns`` entry by entry (a faster path, :func:`grid_columns`).
    coef_bound : mapping of str to float
        Physical bounds on the magnitude of coefficients, by column-name pattern (``fnmatch``;
        the first match counts; in the columns' own units, e.g. a sensor's scale error as a
        fraction): the diagnosis fits within them (bounded least squares), so that columns
        which together mimic another effect at an impossible size cannot take it up. Columns
        that match no pattern are unbounded.
    optional_columns : tuple of str
        Column-name patterns (``fnmatch``) of columns that only some tables have and that are
        zero where a table lacks them (a pressure channel at its range floor): a
        :class:`Correction` fitted with such a column applies to a table without it, and one
        fitted without it to a table with it (coefficient 0), instead of refusing the table.
    """

    name: str
    columns: Callable[..., tuple[np.ndarray, list[str]]]
    grid: tuple = ({},)
    description: str = ""
    separated_by: str = ""
    batch: Callable[..., list] | None = None
    coef_bound: Mapping[str, float] = field(default_factory=dict)
    optional_columns: tuple = ()

    def is_optional(self, name: str) -> bool:
        """Whether a column of this name may be missing from a table (:attr:`optional_columns`)."""
        from fnmatch import fnmatchcase
        return any(fnmatchcase(name, pat) for pat in self.optional_columns)

    def bounds(self, names: Sequence[str]) -> np.ndarray:
        """The |coefficient| bound of each named column (inf: unbounded)."""
        from fnmatch import fnmatchcase
        return np.array([next((b for pat, b in self.coef_bound.items() if fnmatchcase(n, pat)),
                              np.inf) for n in names], float)


def _lever(table: ResidualTable, fn: str) -> np.ndarray:
    n = len(table)
    l1 = table.lever_j1.get(fn)
    l2 = table.lever_j2.get(fn)
    if l1 is None and l2 is None:
        return np.ones(n)
    return (np.zeros(n) if l1 is None else l1) - (np.zeros(n) if l2 is None else l2)


def _seal(table: ResidualTable, fn: str) -> tuple[np.ndarray, np.ndarray]:
    n = len(table)
    return (table.seal_load_piston.get(fn, np.zeros(n)), table.seal_load_rod.get(fn, np.zeros(n)))


def _stack(cols: Sequence[np.ndarray], names: Sequence[str], n: int):
    if not cols:
        return np.zeros((n, 0)), []
    return np.column_stack(cols), list(names)


def _seal_friction(table, v_eps=V_EPS):
    cols, names = [], []
    for fn in table.functions:
        v = table.stroke_velocity[fn]
        th, L = np.tanh(v / v_eps), _lever(table, fn)
        fp, fr = _seal(table, fn)
        cols += [th * fp * L, th * fr * L, th * L]
        names += [f"{fn}:th*F_p*L", f"{fn}:th*F_r*L", f"{fn}:th*L"]
    return _stack(cols, names, len(table))


def _stribeck(table, v_s=0.01, v_eps=0.001):
    # The hump rises on the Coulomb level, F_C (1 + (F_S/F_C − 1) exp(−(v/v_s)²)) (eq. 2.35),
    # and F_C follows the seal loads (eq. 4.8): the hump's columns carry them like the seal
    # friction's. On the plant's seed-3 Stribeck run (working cycles, the difference to its
    # twin, 2 Hz) they explain R² 0.21 at v_s = 0.01 against 0.13 with one constant level per
    # function (the bearing friction's tanh(joint rate)·|joint torque| still explains 0.53 of
    # it: the stronger hump also changes how the loaded boom moves). A third column for the
    # preload's share adds 0.00–0.05 and makes the columns collinear where the seal loads vary
    # little. A table without seal loads gets the constant level.
    cols, names = [], []
    for fn in table.functions:
        v = table.stroke_velocity[fn]
        h = np.tanh(v / v_eps) * np.exp(-(v / v_s) ** 2) * _lever(table, fn)
        fp, fr = _seal(table, fn)
        if np.any(fp) or np.any(fr):
            cols += [h * fp, h * fr]
            names += [f"{fn}:th*exp(-(v/vs)^2)*F_p*L", f"{fn}:th*exp(-(v/vs)^2)*F_r*L"]
        else:
            cols.append(h)
            names.append(f"{fn}:th*exp(-(v/vs)^2)*L")
    return _stack(cols, names, len(table))


def _asymmetric_rod_seal(table, v_eps=V_EPS):
    cols, names = [], []
    for fn in table.functions:
        v = table.stroke_velocity[fn]
        _, fr = _seal(table, fn)
        cols.append((v > 0) * np.tanh(v / v_eps) * fr * _lever(table, fn))
        names.append(f"{fn}:[v>0]*th*F_r*L")
    return _stack(cols, names, len(table))


def _line_pressure_drop(table):
    cols, names = [], []
    for fn in table.functions:
        v, L = table.stroke_velocity[fn], _lever(table, fn)
        cols += [v * L, v * np.abs(v) * L]
        names += [f"{fn}:v*L", f"{fn}:v|v|*L"]
    return _stack(cols, names, len(table))


#: Angles of :attr:`ResidualTable.sensitivity` (Weigher.angle_sensitivities).
SENSITIVITY_ANGLES = ("phi_bm", "phi_4", "gravity")
#: Joint rates of :attr:`ResidualTable.sensitivity` [rad/s] (the gyro differences).
SENSITIVITY_RATES = ("dphi_bm", "dphi_4")


def _has_sensitivity(table: ResidualTable, x: str) -> bool:
    return f"num_{x}" in table.sensitivity and f"den_{x}" in table.sensitivity


def _delta_column(table: ResidualTable, x: str) -> np.ndarray:
    """∂N/∂x − m·∂D/∂x: how the difference-torque residual moves with x (Weigher.angle_sensitivities)."""
    sens = table.sensitivity
    return np.nan_to_num(sens[f"num_{x}"] - table.load * sens[f"den_{x}"])


def _angle_columns(table: ResidualTable) -> list[np.ndarray] | None:
    """δ-columns ∂N/∂θ − m·∂D/∂θ per angle θ the IMUs give (None without sensitivities)."""
    if not all(_has_sensitivity(table, a) for a in SENSITIVITY_ANGLES):
        return None
    return [_delta_column(table, a) for a in SENSITIVITY_ANGLES]


def _sensor_pitch(table: ResidualTable) -> dict[str, np.ndarray]:
    """Pitch against gravity of the IMU behind each sensitivity angle: the boom IMU for φ_BM and
    for the gravity direction (the base motion comes from the boom IMU, 4.5.2.4), the tool
    link's for φ_4 [rad] (up to a constant mounting angle the coefficients absorb)."""
    pg = table.phi_gravity
    return {"phi_bm": pg, "phi_4": pg + table.phi_4, "gravity": pg}


def _rate_columns(table: ResidualTable) -> tuple[list[np.ndarray], list[str]]:
    """δ-columns ∂N/∂q̇ − m·∂D/∂q̇ per joint rate (φ̇_BM, φ̇_4) and their names; empty without them."""
    have = [r for r in SENSITIVITY_RATES if _has_sensitivity(table, r)]
    return [_delta_column(table, r) for r in have], [f"d/d{r}" for r in have]


def _imu_bias(table):
    # An accelerometer bias b turns the inclination an IMU gives by δ ≈ (b_x cos θ − b_z sin θ)/g
    # at pitch θ: per angle θ of the sensitivities, cos θ and sin θ times ∂N/∂θ − m·∂D/∂θ.
    # A gyro bias shifts the joint rates (gyro differences) by a constant ω_b, and with them the
    # stroke velocities the friction compensation reads (tanh(k_tanh·v), eq. 4.11): a standing
    # cylinder looks as if it crept. One column per rate, ∂N/∂q̇ − m·∂D/∂q̇ (coefficient = the
    # rate's bias [rad/s]). Without sensitivities: a constant torque and m (offset of the
    # denominator).
    cols = _angle_columns(table)
    if cols is None:
        return np.column_stack([np.ones(len(table)), table.load]), ["1", "m"]
    pitch = _sensor_pitch(table)
    out, names = [], []
    for a, c in zip(SENSITIVITY_ANGLES, cols, strict=True):
        out += [c * np.cos(pitch[a]), c * np.sin(pitch[a])]
        names += [f"cos*d/d{a}", f"sin*d/d{a}"]
    rates, rate_names = _rate_columns(table)
    return np.column_stack(out + rates), names + rate_names


#: The sensitivity angles and joint rates each IMU's reading enters (position detection, ch. 3:
#: φ_BM from the boom IMU S3 against the chassis IMU S2, φ_4 from the tool link's S4 against S3;
#: the gravity direction of the base motion from S3 and the tilt from S2; the joint rates are the
#: gyro differences, 2.6.5).
IMU_ANGLES = {"s2": ("phi_bm", "gravity"), "s3": ("phi_bm", "phi_4", "gravity"), "s4": ("phi_4",)}
IMU_RATES = {"s2": ("dphi_bm",), "s3": ("dphi_bm", "dphi_4"), "s4": ("dphi_4",)}


def _imu_pitches(table: ResidualTable) -> dict[str, np.ndarray]:
    """Pitch of each IMU from its own accelerometer, atan2(a_x, a_z) below 1 Hz [rad]; from the
    angles where its channels are missing (S2: the tilt, S3: φ_g, S4: φ_g + φ_4). A constant
    mounting angle and the sense are the coefficients' (the columns come as sin and cos)."""
    fallback = {"s2": table.tilt, "s3": table.phi_gravity, "s4": table.phi_gravity + table.phi_4}
    out = {}
    for k, fb in fallback.items():
        ax, az = table.imu.get(f"{k}_ax"), table.imu.get(f"{k}_az")
        p = np.arctan2(ax, az) if ax is not None and az is not None else np.full(len(table), np.nan)
        ok = np.isfinite(p)
        if ok.mean() < 0.5:
            out[k] = np.nan_to_num(fb)
            continue
        out[k] = lowpass(table, p, 1.0, fill_gaps=True)
    return out


def _imu_rates(table: ResidualTable) -> dict[str, np.ndarray]:
    """Each IMU's gyro (about y) [rad/s], NaN as 0; from the joint rates where it is missing."""
    fallback = {"s2": np.zeros(len(table)), "s3": table.dphi_bm, "s4": table.dphi_bm + table.dphi_4}
    out = {}
    for k, fb in fallback.items():
        g = table.imu.get(f"{k}_gy")
        out[k] = np.nan_to_num(g) if g is not None and np.isfinite(g).mean() >= 0.5 else fb
    return out


def _expected_measured_torque(table: ResidualTable) -> np.ndarray:
    """TQ1_model − TQ2_model + m·D: the difference torque the pressures should give. A common
    scale of it is both an IMU's gravity-magnitude error and the pressure sensors' gain."""
    return table.tq1_model - table.tq2_model + table.load * table.denominator


def _imu_scale(table):
    # Scale errors (1 + ε_x, 1 + ε_z) of an accelerometer at pitch θ turn the inclination it gives
    # by (ε_x − ε_z)/2·sin 2θ and scale the specific force it reads. So: the model's gravity torque
    # and D (a common scale of the boom IMU, whose specific force drives the base motion); per
    # moving IMU (S3, S4; the chassis IMU S2 hardly pitches) and per angle its reading enters
    # (IMU_ANGLES), sin 2θ × ∂N/∂θ − m·∂D/∂θ with θ its pitch from its own accelerometer. A gyro
    # scale error ε moves a joint rate by ε·ω (that gyro's own rate), which the friction
    # compensation and the inertial terms read: ω × (∂N/∂q̇ − m·∂D/∂q̇) per IMU and joint rate
    # it enters (IMU_RATES). On the plant's diagnosis protocol these columns explain 0.91 and
    # 0.85 (seeds 3 and 7) of the error a withheld scale error added (its twin difference below
    # 2 Hz), without the gyro terms 0.71 and 0.74, the former columns (TQ_model, m·D, sin 2θ per
    # angle with θ from the angles) 0.45 and 0.76. The chassis IMU's pitch, cos 2θ and the boom
    # IMU's magnitude × 2θ took it to 0.96 on both but fitted other effects as well (a swinging
    # load's error 0.78 instead of 0.18): left out. Without sensitivities: TQ_model + m·D.
    # One column, not TQ_model and m·D apart: the boom IMU's specific force scales the gravity
    # of the machine and of the payload alike (r_diff moves by −s·(TQ_model + m·D)). Apart, the
    # model-torque column alone is nearly an extra boom mass and took a withheld one (seed 13,
    # extra boom mass + IMU delay named as IMU scale + delay). Every coefficient is bounded by
    # IMU_SCALE_BOUND: unbounded, the four gyro columns fitted a seal-friction change as joint
    # rates 0.7–4 times too large (a viscous term), and took an IMU bias on seed 12.
    out, names = [_expected_measured_torque(table)], ["TQ_model+m*D"]
    cols = _angle_columns(table)
    if cols is None:
        return np.column_stack(out), names
    th = _imu_pitches(table)
    ang = dict(zip(SENSITIVITY_ANGLES, cols, strict=True))
    for imu in ("s3", "s4"):
        for a in IMU_ANGLES[imu]:
            out.append(ang[a] * np.sin(2 * th[imu]))
            names.append(f"sin2({imu})*d/d{a}")
    rc, rn = _rate_columns(table)
    rates = {n.removeprefix("d/d"): c for n, c in zip(rn, rc, strict=True)}
    w = _imu_rates(table)
    for imu, rs in IMU_RATES.items():
        for r in rs:
            if r in rates:
                out.append(w[imu] * rates[r])
                names.append(f"w({imu})*d/d{r}")
    return np.column_stack(out), names


def _quadrature(table: ResidualTable, c: np.ndarray) -> np.ndarray:
    """−a·sin φ_g + b·cos φ_g for the least-squares fit c ≈ a·cos φ_g + b·sin φ_g."""
    ph = table.phi_gravity
    ok = np.isfinite(c) & np.isfinite(ph)
    if not ok.any():
        return np.zeros(len(table))
    A = np.column_stack([np.cos(ph[ok]), np.sin(ph[ok])])
    (a, b), *_ = np.linalg.lstsq(A, c[ok], rcond=None)
    return -a * np.sin(ph) + b * np.cos(ph)


def _imu_misalignment(table):
    # An IMU mounted off by δ turns the angle (φ_BM, φ_4) or the gravity direction the estimator
    # uses: r_diff moves by δ·(∂N/∂θ − m·∂D/∂θ), one column per angle (coefficients = angle
    # errors [rad]), from the estimator's own model (Weigher.angle_sensitivities). Without
    # sensitivities: the quadrature of the model torque and of D (rotated gravity at J1 only).
    cols = _angle_columns(table)
    if cols is not None:
        return np.column_stack(cols), [f"d/d{a}" for a in SENSITIVITY_ANGLES]
    tq = _quadrature(table, table.tq1_model - table.tq2_model)
    dq = _quadrature(table, table.denominator)
    return np.column_stack([tq, table.load * dq]), ["quad(TQ_model)", "m*quad(D)"]


#: Cut-off of the zero-phase smoothing of cylinder forces before they are differentiated [Hz].
FORCE_SMOOTH_HZ = 5.0


def _sensor_time_lag(table):
    # The IMUs (pose, rates, accelerations) lag the pressures by d. With the pose late by d,
    # the measured torque F(t)·L(φ(t−d)) and the model T~(φ(t−d)) miss the truth
    # F(t)·L(φ(t)) = T~(φ(t)) by −d·(F·dL/dt − dT~/dt) = d·L·dF/dt, since dT~/dt = L·dF/dt +
    # F·dL/dt: the pressures lead the pose. One column, coefficient = d [s]. The force is
    # smoothed (zero phase) before the derivative, else pressure noise swamps it.
    forces = table.cylinder_forces()
    if forces:
        c = np.zeros(len(table))
        for fn, F in forces.items():
            c += _lever(table, fn) * time_derivative(table, lowpass(table, F, FORCE_SMOOTH_HZ, fill_gaps=True))
        return c[:, None], ["sum L*dF/dt"]
    tqm = table.tq1_model - table.tq2_model     # no forces: the torques' rates
    d1 = time_derivative(table, tqm)
    d2 = time_derivative(table, _expected_measured_torque(table))
    return np.column_stack([d1, d2]), ["d/dt TQ_model", "d/dt TQ_meas~"]


def _boom_force(table):
    """The specific force at J1 in K3, (z, x) [m/s²]: the estimator's where it gives it
    (:attr:`ResidualTable.boom_specific_force_x`), else gravity alone, g·(cos φ_g, −sin φ_g)
    (at rest the specific force points up; K3's x turns up with φ_BM)."""
    if table.boom_specific_force_x is not None and table.boom_specific_force_z is not None:
        return table.boom_specific_force_z, table.boom_specific_force_x, ["f_J1,z", "f_J1,x"]
    ph = table.phi_gravity
    return GRAVITY * np.cos(ph), -GRAVITY * np.sin(ph), ["g*cos(phi_g)", "-g*sin(phi_g)"]


def _extra_boom_mass(table):
    # a part rigid on the boom (mass m at r, inertia I_c about its CoG) adds
    # [r × m·f(r)]_y + I_c·ω̇ = h_z·f_x − h_x·f_z + (m|r|² + I_c)·ω̇ to TQ1 alone (eq. 4.23 with
    # the first moment h = m·r; the centripetal part is parallel to r); without the boom's
    # motion gravity alone
    fz, fx, names = _boom_force(table)
    if table.boom_domega is not None:
        return np.column_stack([fz, fx, table.boom_domega]), names + ["domega_boom"]
    return np.column_stack([fz, fx]), names


def _inertia_error(table):
    # the parts' tolerances: the boom's first moment and inertia (eq. 4.48's reduced model,
    # h × f_J1 + Θ·ω̇, as a part on the boom) and the mass of the parts behind J2, which the
    # solver weighs as payload whatever their CoG (eq. 4.42: m·D; their inertia's couple acts
    # at J1 and J2 alike and cancels in the difference). Without the boom motion the angular
    # accelerations at J1 and J2 only
    if table.boom_specific_force_x is not None and table.boom_domega is not None:
        fz, fx, names = _boom_force(table)
        return (np.column_stack([fz, fx, table.boom_domega, table.denominator]),
                names + ["domega_boom", "D"])
    return (np.column_stack([table.ddphi_bm, table.ddphi_bm + table.ddphi_4]),
            ["ddphi_bm", "ddphi_bu"])


def _hose_forces(table):
    # Hoses bent by the motion act as joint springs (4.5.2.3: their bending forces act on TQ1 at
    # J1 and TQ2 at J2): −k1 (φ_BM − φ_BM,0) at J1 and −k2 (φ_4 − φ_4,0) at J2, whose
    # difference r_diff = res1 − res2 is linear in the two joint angles. A quadratic in the
    # angles (six columns, before December 21) also fits any smooth pose function (an oil
    # mass, an extra boom mass at rest). Either way the seed-11 plant run names a withheld hose
    # force as the oil mass (R² 0.99 of its twin difference there; the oil-mass fit on the
    # loaded recording predicts the empty one better, by 2.2 standard errors over the blocks).
    a, b = table.phi_bm, table.phi_4
    return np.column_stack([np.ones(len(table)), a, b]), ["1", "phi_bm", "phi_4"]


def range_floor_mask(p: np.ndarray) -> np.ndarray | None:
    """Samples where a gauge pressure channel reads its range floor, or None when it does not
    clip: :func:`dynweisys.hydraulics.range_floor`, the rule by which the calibration finds
    the floor and the weigher substitutes the readings there (where the offset then does not
    show)."""
    return range_floor(p)[1]


def _pressure_sensor_errors(table):
    # The gain term uses the *expected* measured torque TQ_model + m·D, not the pressures:
    # the measured pressures contain the residual itself, and a signature that contains the
    # residual "explains" it in combination with the model-torque columns. The offsets: a
    # constant force A_A·o_A − A_B·o_B per function (L), except where a chamber's sensor reads
    # its range floor (a cavitating rod side reads 0 bar whatever its offset): there that
    # chamber's offset does not show, so a channel with a floor adds [at floor]·L, whose
    # coefficient is minus that chamber's share of the offset force. On the plant's diagnosis
    # protocol (seed 11, the boom rod side at its floor in 19 % of the samples) L per function
    # explained R² 0.70 of a withheld pressure-sensor error's twin difference, with the floor
    # columns 0.99; the held-out correction then left 3.2 kg of the 13.5 kg it added instead
    # of 8.1.
    cols, names = [], []
    for fn in table.functions:
        L = _lever(table, fn)
        cols.append(L)
        names.append(f"{fn}:L")
        for sd in "ab":
            key = f"p_{fn}_{sd}"
            m = range_floor_mask(table.pressure[key]) if key in table.pressure else None
            if m is not None:
                cols.append(np.where(m, L, 0.0))
                names.append(f"{fn}:floor_{sd}*L")
    cols.append(_expected_measured_torque(table))
    names.append("TQ_model+m*D")
    return _stack(cols, names, len(table))


def _oil_temperature(table, v_eps=V_EPS):
    cols, names = [], []
    for fn in table.functions:
        v, L = table.stroke_velocity[fn], _lever(table, fn)
        cols += [v * L, np.tanh(v / v_eps) * L]
        names += [f"{fn}:v*L", f"{fn}:th*L"]
    return _stack(cols, names, len(table))


def _oil_mass(table):
    # With the model's oil torques (thesis 4.5.2.2: oil volume from the strokes and the areas,
    # at the barrels' CoGs, under the chassis' specific force) the shape is known and one
    # coefficient, the density, is left. The four free gravity-lever columns of the fallback
    # also fit other smooth pose functions: withheld hose forces went to them on the plant's
    # diagnosis protocol (R² 0.99 of the hose's twin difference, seeds 11, 12, 13), of which
    # the model's column explains 0.60–0.61, with densities of 3 500–3 900 kg/m³.
    if table.oil_torque_j1 is not None and table.oil_torque_j2 is not None:
        col = np.nan_to_num(table.oil_torque_j1 - table.oil_torque_j2)
        return col[:, None], ["rho"]
    ph = table.phi_gravity
    cols, names = [], []
    for fn in sorted(table.stroke):
        s = table.stroke[fn]
        cols += [s * GRAVITY * np.cos(ph), s * GRAVITY * np.sin(ph)]
        names += [f"{fn}:s*g*cos", f"{fn}:s*g*sin"]
    return _stack(cols, names, len(table))


def _elastic_deflection(table):
    m = table.load
    return (np.column_stack([m * np.cos(table.phi_bm), m * np.sin(table.phi_bm)]),
            ["m*cos(phi_bm)", "m*sin(phi_bm)"])


def _pendulum_response(t: np.ndarray, u: np.ndarray, omega: float, zeta: float) -> np.ndarray:
    """θ and θ̇ of θ̈ + 2ζωθ̇ + ω²θ = u (bilinear discretisation at the mean step) [rad, rad/s]."""
    if t.size < 3:
        return np.zeros((t.size, 2))
    dt = float(np.median(np.diff(t)))
    den = [1.0, 2 * zeta * omega, omega ** 2]
    b0, a0 = signal.bilinear([1.0], den, fs=1.0 / dt)
    b1, a1 = signal.bilinear([1.0, 0.0], den, fs=1.0 / dt)
    u = np.nan_to_num(u)
    return np.column_stack([signal.lfilter(b0, a0, u), signal.lfilter(b1, a1, u)])


SWING_MAX_ANGLE = 0.6
"""Bound of the direction a hanging load is driven to, |θ_eq| [rad] (project choice: beyond it a
sample's f_L is noise or a shock, not a direction a load on a rope follows)."""


SWING_LENGTHS = np.geomspace(0.3, 3.0, 40)
"""Pendulum lengths the swinging-payload signature tries [m]: 6 % apart, since its phase
drifts over a recording (the plant's diagnosis protocol, seed 3: 8 % off the best length left
34 kg RMS of the 56 kg the swing added instead of 22 kg). The length is the equivalent
pendulum's, (I + m·l²)/(m·l) for a load of inertia I about its CoG (there 0.648 m for a
1024-kg block on 0.59 m)."""

SWING_PITCH_TAU = 3.0
"""Time constant of the complementary filter behind the boom's pitch that the swinging-payload
signature turns f_L with [s] (project choice: longer than a swing, shorter than a drift)."""


def _boom_pitch(table, tau=SWING_PITCH_TAU):
    """The boom's pitch against gravity for a pendulum to swing in [rad]: φ_g = φ_BM + tilt
    at low frequency, the boom IMU's (S3) integrated gyro above ``1/(2π τ)``.

    φ_g takes the chassis tilt from the direction of its specific force (eq. A.14): the
    *apparent* tilt, which a drive over bumps throws about by tens of degrees (the plant's
    diagnosis protocol: 30° peak to peak in 5 s), and a pendulum turned by it swings in a frame
    that rocks with the chassis. The complementary filter ψ̇ = ω + (φ_g − ψ)/τ, i.e. a first-order
    low-pass of φ_g + τ·ω, keeps the gyro's short-term angle and φ_g's long-term one. Without
    ``s3_gy`` it is φ_g."""
    ph = table.phi_gravity
    gy = table.imu.get("s3_gy")
    if gy is None or not np.isfinite(gy).any():
        return ph

    def filt(t, phi, w):
        if t.size < 2:
            return phi
        dt = float(np.median(np.diff(t)))
        a = math.exp(-dt / tau)
        u = phi + tau * np.nan_to_num(w)
        # starts on φ_g
        return signal.lfilter([1.0 - a], [1.0, -a], u, zi=[phi[0] - (1.0 - a) * u[0]])[0]

    return per_recording(table, filt, ph, gy)


def _swinging_payload(table, length=1.0, zeta=0.05):
    m = table.load
    if table.specific_force_x is None or table.specific_force_z is None:
        # older tables without f_L: the pendulum driven by the boom's angular acceleration
        omega = float(np.sqrt(GRAVITY / length))
        resp = per_recording(table, lambda t, u: _pendulum_response(t, u, omega, zeta),
                             table.ddphi_bm)
        return (np.column_stack([m * omega ** 2 * resp[:, 0], m * omega * resp[:, 1]]),
                ["m*w^2*theta", "m*w*dtheta"])
    # A load on a hinge at the payload point, its CoG ``length`` below, is driven by the specific
    # force there, f_L (eq. 4.25; the accelerometer sense: up at rest), turned from boom axes K3
    # into the gravity frame by the boom's pitch (:func:`_boom_pitch`). θ is the rope's angle
    # from the downward vertical (about +y, x forward): n = (sin θ, −cos θ) from hinge to CoG,
    # t = (cos θ, sin θ). The load pulls on
    # the hinge with F = −m·f_L − m·l·θ̈·t + m·l·θ̇²·n (Newton for the load); the estimator
    # (rigid payload) expects −m·f_L, and the rest, ΔF, enters TQ1 − TQ2 with the lever r_N
    # (the J1→J2 vector, fixed in K3): [r_N × ΔF]_y = r_x·(−ΔF_z) + r_z·ΔF_x in K3 axes. So the
    # columns are ΔF in K3 and the coefficients r_N's components, up to the sign of D (on the
    # plant's diagnosis protocol fitted as 0.10 and 2.98 m, seed 7, for the reference loader's
    # r_N = (2.95, 0) m). θ is integrated from the pull
    # −f_L (:func:`_swing_states`); θ̇² is the rope's centripetal pull. The centripetal term and
    # the direction of ΔF matter most where the boom is near level (the tangential force then
    # has almost no lever).
    return _swinging_payload_grid(table, [{"length": length, "zeta": zeta}])[0]


def _swing_inputs(table):
    """Load, cos/sin of the boom's pitch, the pull g − a at the hinge in the gravity frame
    (gaps filled) and where the load hangs."""
    m = table.load
    fx, fz = table.specific_force_x, table.specific_force_z
    psi = _boom_pitch(table)
    c, s = np.cos(psi), np.sin(psi)
    fxw, fzw = fx * c + fz * s, -fx * s + fz * c
    ok = np.isfinite(fxw) & np.isfinite(fzw) & (fzw > 0)
    # beyond SWING_MAX_ANGLE from the vertical a sample's f_L is a shock, not a pull to follow
    ok &= np.abs(np.arctan2(fxw, np.where(ok, fzw, 1.0))) <= SWING_MAX_ANGLE

    def fill(t, x, good):
        if good.any() and not good.all():
            idx = np.arange(t.size)
            return np.interp(idx, idx[good], x[good])
        return x

    gx = -per_recording(table, fill, np.where(ok, fxw, 0.0), ok)
    gz = -per_recording(table, fill, np.where(ok, fzw, GRAVITY), ok)
    # the load hangs where it is known and positive (a weighing-time table without any known
    # payload: where the estimate is positive)
    known = np.isfinite(table.payload_true)
    hang = (known if known.any() else np.ones(len(table), bool)) & (m > 0)
    return m, c, s, gx, gz, hang


def _swing_columns(m, c, s, length, th, w, acc):
    ct, sn = np.cos(th), np.sin(th)
    dfx = m * length * (-acc * ct + w ** 2 * sn)                     # ΔF, gravity frame
    dfz = m * length * (-acc * sn - w ** 2 * ct)
    return (np.column_stack([dfx * c - dfz * s, dfx * s + dfz * c]),
            ["m*dF_x(K3)", "m*dF_z(K3)"])


def _swing_states(t, gx, gz, known, lengths, zetas):
    """Angle θ, rate θ̇ and acceleration θ̈ of loads on ropes of ``lengths`` [m] (array (G,),
    damping ratios ``zetas`` alike) driven by the pull g − a = (gx, gz) at their hinge (gravity
    frame, x forward, z up) [m/s²]: l·θ̈ = gx·cos θ + gz·sin θ − 2ζω·l·θ̇ with ω = √(g/l), θ
    from the downward vertical about +y; (n, G, 3) [rad, rad/s, rad/s²], vectorised over the G
    pendulums. The restoring pull follows |g − a| sample by sample (a load bounced up and down
    swings at another rate: in a prototype on the plant's diagnosis protocol, seed 7, a
    constant ω left 6 kg RMS more of the swing's error). Each hangs at rest along the pull
    whenever a run of known payload starts (the load was just lifted off). Classical
    Runge-Kutta with steps of ω·h ≤ 0.1 for the stiffest pendulum (the others integrate a
    little finer than alone), the pull interpolated linearly between samples."""
    n, G = t.size, lengths.size
    out = np.zeros((n, G, 3))
    il = 1.0 / lengths
    cdamp = 2.0 * zetas * np.sqrt(GRAVITY / lengths)
    omax = float(np.sqrt(GRAVITY / lengths.min())) if G else 0.0
    dts = np.diff(t, prepend=t[0] if n else 0.0)
    th, w = np.zeros(G), np.zeros(G)
    x0 = z0 = 0.0
    prev = False

    def f(th, w, x, z):
        return (x * np.cos(th) + z * np.sin(th)) * il - cdamp * w

    for k in range(n):
        kn = bool(known[k])
        x, z = float(gx[k]), float(gz[k])
        if kn and not prev:
            th, w, x0, z0 = np.full(G, math.atan2(x, -z)), np.zeros(G), x, z
        prev = kn
        if not kn:
            continue
        dt = float(dts[k])
        if dt > 0.0:
            sub = max(1, math.ceil(omax * dt / 0.1))
            h = dt / sub
            dx, dz = (x - x0) / sub, (z - z0) / sub
            for j in range(sub):
                xa, za = x0 + j * dx, z0 + j * dz
                xm, zm = xa + 0.5 * dx, za + 0.5 * dz
                k1w = f(th, w, xa, za)
                t2, w2 = th + 0.5 * h * w, w + 0.5 * h * k1w
                k2w = f(t2, w2, xm, zm)
                t3, w3 = th + 0.5 * h * w2, w + 0.5 * h * k2w
                k3w = f(t3, w3, xm, zm)
                t4, w4 = th + h * w3, w + h * k3w
                k4w = f(t4, w4, xa + dx, za + dz)
                th = th + h / 6.0 * (w + 2 * w2 + 2 * w3 + w4)
                w = w + h / 6.0 * (k1w + 2 * k2w + 2 * k3w + k4w)
        x0, z0 = x, z
        out[k, :, 0], out[k, :, 1], out[k, :, 2] = th, w, f(th, w, x, z)
    return out


def _swinging_payload_grid(table, grid):
    """The swinging-payload columns for every entry of ``grid`` at once (a tenth of the time of
    one entry after the other on a plant recording)."""
    if table.specific_force_x is None or table.specific_force_z is None:
        return [_swinging_payload(table, **p) for p in grid]
    m, c, s, gx, gz, hang = _swing_inputs(table)
    out = []
    step = max(1, min(len(grid), int(2e7 // max(1, 3 * len(table)))))   # states ≤ 160 MB
    for i in range(0, len(grid), step):
        chunk = grid[i:i + step]
        L = np.array([float(p.get("length", 1.0)) for p in chunk])
        Z = np.array([float(p.get("zeta", 0.05)) for p in chunk])
        st = np.zeros((len(table), len(chunk), 3))
        for r in np.unique(table.recording_id):
            sel = np.flatnonzero(table.recording_id == r)
            st[sel] = _swing_states(table.time[sel], gx[sel], gz[sel], hang[sel], L, Z)
        out += [_swing_columns(m, c, s, L[j], st[:, j, 0], st[:, j, 1], st[:, j, 2])
                for j in range(len(chunk))]
    return out


def _since_stop(t: np.ndarray, v: np.ndarray, v_still: float) -> tuple[np.ndarray, np.ndarray]:
    """Time since the last stop [s] (inf before any move) and sign of the last move."""
    moving = np.abs(v) >= v_still
    idx = np.arange(t.size)
    last = np.maximum.accumulate(np.where(moving, idx, -1))
    has = last >= 0
    since = np.where(has, t - t[np.clip(last, 0, None)], np.inf)
    sgn = np.where(has, np.sign(v[np.clip(last, 0, None)]), 0.0)
    since[moving] = np.inf
    return since, sgn


def _standstill_settling(table, tau=1.0, v_still=V_STILL):
    cols, names = [], []
    for fn in table.functions:
        def feat(t, v):
            since, sgn = _since_stop(t, v, v_still)
            return np.exp(-since / tau) * sgn
        f = per_recording(table, feat, table.stroke_velocity[fn])
        cols.append(f * _lever(table, fn))
        names.append(f"{fn}:exp(-t_stop/tau)*sgn")
    return _stack(cols, names, len(table))


def _bearing_friction(table, w_eps=W_EPS):
    return (np.column_stack([np.tanh(table.dphi_bm / w_eps) * np.abs(table.tq1_meas),
                             -np.tanh(table.dphi_4 / w_eps) * np.abs(table.tq2_meas)]),
            ["th(dphi_bm)*|TQ1|", "-th(dphi_4)*|TQ2|"])


#: The diagnosis candidates, one per effect of the registry.
SIGNATURES: dict[str, Signature] = {s.name: s for s in [
    Signature("seal_friction", _seal_friction, description="seal friction coefficients off "
              "(eq. 4.10): tanh(v)·seal loads per function",
              separated_by="lifting and lowering at two or more speeds with two test weights (its level follows the seal load, not the speed)",
              coef_bound={"*F_p*": SEAL_MU_BOUND, "*F_r*": SEAL_MU_BOUND}),
    Signature("stribeck", _stribeck, tuple({"v_s": v} for v in (0.005, 0.01, 0.02, 0.05)),
              "Stribeck rise at low stroke velocity: tanh(v)·exp(−(v/v_s)²)",
              separated_by="very slow lifting and lowering (below about 0.02 m/s) against normal speed"),
    Signature("asymmetric_rod_seal", _asymmetric_rod_seal,
              description="rod seal friction differs with direction: [v>0]·F_sealRod",
              separated_by="lifting and lowering at the same speed (it differs between extension and retraction)"),
    Signature("line_pressure_drop", _line_pressure_drop,
              description="line pressure drop between sensor and cylinder: v, v|v| per function",
              separated_by="lifting and lowering at several speeds at one oil temperature (terms in v and v|v|)"),
    Signature("imu_bias", _imu_bias, description="accelerometer and gyro offsets: turned "
              "inclination (cos/sin of the IMU pitch × angle sensitivities) and joint rates off by "
              "a constant (rate sensitivities: the friction compensation sees a creeping cylinder); "
              "without them a constant torque and denominator offset",
              separated_by="a minute at standstill (the gyro zeros) and the IMU output calibration "
              "on a dividing head (thesis 3.6)"),
    Signature("imu_scale", _imu_scale, description="IMU scale errors: model gravity torque and "
              "payload torque scale, sin 2θ × angle sensitivities per IMU, gyro rate × rate "
              "sensitivities",
              separated_by="the IMU output calibration on a dividing head (thesis 3.6)",
              coef_bound={"*": IMU_SCALE_BOUND}),
    Signature("imu_misalignment", _imu_misalignment, description="IMU mounting angle: the angle "
              "sensitivities (without them rotated gravity, quadrature torques)",
              separated_by="standstill at several poses against a reference inclinometer (the mounting calibration)"),
    Signature("sensor_time_lag", _sensor_time_lag, description="IMU vs pressure time lag: "
              "d/dt of the torques [coefficient = lag in s]",
              separated_by="abrupt starts and stops of the boom (the lag shows on the force derivative)"),
    Signature("extra_boom_mass", _extra_boom_mass, description="unmodelled mass on the boom: "
              "its moment times the specific force at J1, its inertia times the boom's angular "
              "acceleration",
              separated_by="standstill at several boom angles with two test weights (it does not scale with the payload)"),
    Signature("inertia_error", _inertia_error, description="mass, CoG and inertia tolerances: "
              "the boom's first moment (× the specific force at J1) and inertia (× its angular "
              "acceleration), the mass of the parts behind J2 (weighed as payload)",
              separated_by="fast boom accelerations with and without a test weight"),
    Signature("hose_forces", _hose_forces, description="hose bending forces: joint springs at J1 "
              "and J2 (linear in the joint angles)",
              separated_by="standstill over the whole range of boom and bucket angles, empty"),
    Signature("oil_mass", _oil_mass, description="oil mass in the cylinders: the model's oil "
              "torques × density (without them stroke × gravity lever)",
              coef_bound={"rho": OIL_DENSITY_BOUND},
              separated_by="standstill at one boom angle with different bucket strokes"),
    Signature("elastic_deflection", _elastic_deflection, description="elastic deflection "
              "under load: load × pose",
              separated_by="standstill with several test weights at several boom angles (it grows with the load)"),
    Signature("swinging_payload", _swinging_payload,
              tuple({"length": round(float(v), 3), "zeta": z} for v in SWING_LENGTHS
                    for z in (0.02, 0.05, 0.12)),
              "swinging payload: the hinge force of a load on a rope (pendulum √(g/l)) driven by "
              "the specific force f_L",
              separated_by="the same cycles with a rigidly held test weight",
              batch=_swinging_payload_grid),
    Signature("standstill_settling", _standstill_settling,
              tuple({"tau": v} for v in (0.3, 1.0, 3.0)),
              "settling after stops (A.6): exp(−t/τ)·sign of the last move",
              separated_by="long standstills after moves in both directions"),
    Signature("pressure_sensor_errors", _pressure_sensor_errors, description="pressure "
              "sensor offset and gain: constant and pressure × lever per function",
              optional_columns=("*:floor_*",),
              separated_by="a zero and span check of the pressure sensors against a reference gauge"),
    Signature("oil_temperature", _oil_temperature, description="oil temperature off the "
              "calibration: viscous and Coulomb level per function",
              separated_by="the same moves at two oil temperatures"),
    Signature("bearing_friction", _bearing_friction, description="joint bearing friction "
              "(A.9): tanh(joint rate)·|joint torque|",
              separated_by="slow boom moves with two test weights (it follows the joint load, not the seal load)"),
]}


def signature_columns(signature: Signature | str, table: ResidualTable,
                      params: Mapping | None = None) -> tuple[np.ndarray, list[str]]:
    """Columns of a signature on a table, NaN replaced by 0.

    Parameters
    ----------
    signature : Signature or str
    table : ResidualTable
    params : mapping, optional
        Non-linear parameters (one entry of ``signature.grid``).

    Returns
    -------
    X : ndarray (n, k)
        Contribution to r_diff per unit coefficient [N m / coefficient unit].
    names : list of str
    """
    sig = SIGNATURES[signature] if isinstance(signature, str) else signature
    X, names = sig.columns(table, **dict(params or {}))
    X = np.nan_to_num(np.asarray(X, float).reshape(len(table), -1), nan=0.0, posinf=0.0,
                      neginf=0.0)
    return X, names


def grid_columns(signature: Signature | str, table: ResidualTable
                 ) -> list[tuple[dict, np.ndarray, list[str]]]:
    """:func:`signature_columns` for every entry of the signature's grid: ``[(params, X,
    names), …]`` (through its ``batch`` when it has one)."""
    sig = SIGNATURES[signature] if isinstance(signature, str) else signature
    grid = list(sig.grid)
    if sig.batch is None or len(grid) < 2:
        return [(dict(p), *signature_columns(sig, table, p)) for p in grid]
    out = []
    for p, (X, names) in zip(grid, sig.batch(table, grid), strict=True):
        X = np.nan_to_num(np.asarray(X, float).reshape(len(table), -1), nan=0.0, posinf=0.0,
                          neginf=0.0)
        out.append((dict(p), X, names))
    return out


@dataclass(frozen=True)
class CorrectionTerm:
    """One fitted effect: signature × coefficients.

    Attributes
    ----------
    effect : str
    params : dict
        The chosen non-linear parameters.
    coefficients : ndarray (k,)
        Fitted coefficients (units per column of the signature).
    column_names : tuple of str
    """

    effect: str
    params: dict = field(default_factory=dict)
    coefficients: np.ndarray = field(default_factory=lambda: np.zeros(0))
    column_names: tuple = ()


def _align_optional(term, X: np.ndarray, names: Sequence[str]):
    """The table's columns in the order of a correction term's, where they differ only by the
    signature's optional columns (:attr:`Signature.optional_columns`): a missing one is zero,
    an extra one is left out (its coefficient would be 0). Otherwise unchanged."""
    sig = SIGNATURES.get(term.effect)
    if sig is None or not sig.optional_columns:
        return X, names
    have, want = list(names), list(term.column_names)
    if not all(sig.is_optional(n) for n in set(have) ^ set(want)):
        return X, names
    out = np.zeros((X.shape[0], len(want)))
    for j, n in enumerate(want):
        if n in have:
            out[:, j] = X[:, have.index(n)]
    return out, want


@dataclass(frozen=True)
class Correction:
    """An estimator correction: fitted signatures subtracted from the difference torque.

    Takes the same kind of :class:`ResidualTable` the diagnosis used (filled by the Weigher at
    weighing time; the payload then comes from the estimate since no truth is known) and
    returns the torque to subtract from TQ1_meas − TQ2_meas [N m], or the corrected payload
    [kg].

    Attributes
    ----------
    terms : tuple of CorrectionTerm

    Examples
    --------
    >>> import numpy as np
    >>> from dynweisys.gap.residuals import ResidualTable
    >>> n = 3
    >>> tb = ResidualTable.from_dict({k: np.zeros(n) for k in ("payload_true", "payload_est",
    ...     "tq1_meas", "tq2_meas", "tq1_model", "tq2_model", "phi_bm", "phi_4")}
    ...     | {"time": np.arange(n) * 0.01, "denominator": np.full(n, 20.0)})
    >>> c = Correction((CorrectionTerm("imu_bias", {}, np.array([40.0, 0.0]), ("1", "m")),))
    >>> c.payload(tb).tolist()
    [-2.0, -2.0, -2.0]
    """

    terms: tuple = ()

    @property
    def effects(self) -> tuple[str, ...]:
        """Names of the corrected effects."""
        return tuple(t.effect for t in self.terms)

    def torque(self, table: ResidualTable) -> np.ndarray:
        """Correction of TQ1_meas − TQ2_meas [N m] (subtract it)."""
        out = np.zeros(len(table))
        for term in self.terms:
            X, names = signature_columns(term.effect, table, term.params)
            if term.column_names and tuple(names) != tuple(term.column_names):
                X, names = _align_optional(term, X, names)
            if term.column_names and tuple(names) != tuple(term.column_names):
                lacks = [what for what, gone in (
                    ("the angle sensitivities: weigh with Weigher.run(..., angle_sensitivities=True)",
                     not table.sensitivity),
                    ("the oil torques: weigh with Weigher.run(..., oil_torques=True)",
                     "rho" in term.column_names and table.oil_torque_j1 is None)) if gone]
                raise ValueError(
                    f"the {term.effect} correction was fitted on columns {list(term.column_names)}, "
                    f"this table gives {list(names)}" + "".join(f" (it lacks {w})" for w in lacks))
            out += X @ np.asarray(term.coefficients, float)
        return out

    def payload(self, table: ResidualTable) -> np.ndarray:
        """Corrected payload m_est − torque / D [kg]."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return table.payload_est - self.torque(table) / table.denominator

    def apply(self, table: ResidualTable) -> ResidualTable:
        """A corrected copy: TQ1_meas reduced by :meth:`torque`, payload by torque / D.

        Only the difference ΔTQ1 − ΔTQ2 is determined by the diagnosis; the whole correction is
        booked on J1.
        """
        tq = self.torque(table)
        with np.errstate(divide="ignore", invalid="ignore"):
            m = table.payload_est - tq / table.denominator
        return replace(table, tq1_meas=table.tq1_meas - tq, payload_est=m)


def _make_correction(name: str):
    def correction(table: ResidualTable, coefficients, **params) -> np.ndarray:
        X, _ = signature_columns(name, table, params)
        return X @ np.asarray(coefficients, float)
    correction.__name__ = f"correct_{name}"
    correction.__doc__ = (f"Torque correction of {name!r}: signature columns @ coefficients, to "
                          "subtract from TQ1_meas − TQ2_meas [N m].")
    return correction


#: Correction functions ``(table, coefficients, **params) -> torque [N m]`` per effect.
CORRECTIONS: dict[str, Callable[..., np.ndarray]] = {k: _make_correction(k) for k in SIGNATURES}


def registry_signature(name: str) -> Callable[..., np.ndarray]:
    """Adapter for the ``signature`` slot of :data:`dynweisys.effects.EFFECTS`.

    Returns ``signature(quantities, **params) -> ndarray (n, k)`` where ``quantities`` is the
    flat mapping of :meth:`ResidualTable.from_dict`.
    """
    def signature_fn(quantities: Mapping[str, np.ndarray], **params) -> np.ndarray:
        table = (quantities if isinstance(quantities, ResidualTable)
                 else ResidualTable.from_dict(quantities))
        return signature_columns(name, table, params)[0]
    signature_fn.__name__ = f"signature_{name}"
    return signature_fn


def registry_correction(name: str) -> Callable[..., Correction]:
    """Adapter for the ``correction`` slot: ``factory(coefficients, **params) -> Correction``."""
    def factory(coefficients, **params) -> Correction:
        X_names = ()
        return Correction((CorrectionTerm(name, dict(params), np.asarray(coefficients, float),
                                          X_names),))
    factory.__name__ = f"correction_{name}"
    return factory


def register_all() -> list[str]:
    """Fill the ``signature`` and ``correction`` slots of the effects registry.

    Only effects present in both :data:`SIGNATURES` and :data:`dynweisys.effects.EFFECTS` are
    registered; returns their names. Call it once (e.g. from ``dynweisys/gap/__init__``'s user
    or the effects module's end) — importing this module has no side effect.
    """
    from dynweisys import effects  # estimator side of the wall: allowed

    done = []
    for name in SIGNATURES:
        if name in effects.EFFECTS:
            effects.register_signature(name, registry_signature(name))
            effects.register_correction(name, registry_correction(name))
            done.append(name)
    return done

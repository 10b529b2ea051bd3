"""Hydraulic cylinder forces: pressures, seal loads, friction, line pressure drop.

Pure functions (scalars and NumPy arrays alike) for thesis section 4.1 (eqs. 4.1–4.11),
the friction background of 2.9, the line pressure drop of 1.2.4 and appendix A.8
(eqs. A.17–A.26), and the sample validation that turns bad input into flags.

Sign conventions
----------------
* Pressures are **gauge** pressures [Pa] (relative to atmosphere). With gauge pressures the
  atmosphere acting on the rod end drops out and eq. 4.3 holds as written.
* The stroke velocity ``v`` [m/s] is positive when the cylinder **extends** (for the boom of a
  front loader: boom up).
* A force is positive when the cylinder **pushes** (extends).
* Friction acts against the motion (thesis 4.1.2.2: "if the cylinder speed is positive the
  measured cylinder force F_cyl_raw is higher than F_load"). The friction force returned by
  :func:`friction_force` carries the sign of ``v`` (eq. 4.11) and the force the structure
  sees is

      F_cyl = F_raw − F_friction(v)                        (eqs. 4.1, 4.2)

  i.e. when extending the pressures must overcome friction in addition to the load.
* Line pressure drop (eqs. 1.4, A.22): while extending, oil flows *into* chamber A through its
  line (the sensor reads more than the chamber) and *out of* chamber B (the sensor reads less):
  p_A = p_A,meas − Δp_A, p_B = p_B,meas + Δp_B with Δp signed by the flow, so the same formula
  holds for retraction.

Multiple cylinders of one hydraulic function share their pressures p_A and p_B (Table A.5:
two cylinders per function); the function's force and friction are sums over its cylinders.
The line drop of a function is a property of its line, carrying the flow of all its cylinders.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field

import numpy as np

from dynweisys.flags import SampleFlag
from dynweisys.machine import CylinderSpec

__all__ = [
    "correct_pressures",
    "substitute_clipped",
    "range_floor",
    "FLOOR_TOLERANCE",
    "FLOOR_KEYS",
    "VACUUM_GAUGE_PRESSURE",
    "FrictionCoefficients",
    "THESIS_FRICTION",
    "K_TANH_DEFAULT",
    "LineDrop",
    "ISO_VG46",
    "walther_viscosity",
    "viscosity_ratio",
    "DEFAULT_PRESSURE_RANGE",
    "DEFAULT_END_STROKE_MARGIN",
    "raw_force",
    "function_raw_force",
    "seal_load_rod",
    "seal_load_piston",
    "friction_magnitude",
    "friction_force",
    "function_friction_force",
    "line_pressure_drop",
    "chamber_pressures",
    "identify_line_drop",
    "end_stroke",
    "pressure_flags",
    "velocity_flags",
]

# ---------------------------------------------------------------------------------------------
# documented defaults
# ---------------------------------------------------------------------------------------------

#: tanh transition gain k_tanh of eq. 4.11 [s/m]. Not given in the thesis. Chosen so that the
#: friction reaches 96 % of its sliding value at 5 mm/s (tanh(400 · 0.005) = tanh(2) = 0.964),
#: well below the slowest calibration movement of the thesis (≈ 0.015 m/s, 4.1.2.2, where
#: tanh(6) = 1 − 1.2e-5) and above the drift at standstill that must not count as sliding (A.6).
K_TANH_DEFAULT = 400.0

#: Sensor range for validation, gauge [Pa]: −2 bar … +300 bar. The lower limit lets sensor noise
#: around zero through (a gauge pressure cannot fall much below 0); 300 bar is a common
#: full-scale value for mobile hydraulic pressure transmitters above the ≈ 200 bar relief
#: setting of tractor loader circuits (our choice, not from the thesis).
DEFAULT_PRESSURE_RANGE = (-2.0e5, 300.0e5)

#: Distance to an end stop below which a cylinder counts as "at the end stroke" [m]
#: (thesis 4.1.1, fig. 4.4: at and near the end stops — end-stroke damping — the force is not
#: measurable by pressures). 10 mm: our choice, of the order of an end-stroke damping length.
DEFAULT_END_STROKE_MARGIN = 0.010


@dataclass(frozen=True)
class FrictionCoefficients:
    """Coefficients of the seal-load friction model, eqs. 4.8 and 4.11.

    F_friction = tanh(k_tanh · v) · (k1 · F_sealPiston + k2 · F_sealRod + k3), per cylinder.

    Parameters
    ----------
    k1 : float
        Factor on the piston-seal load [-].
    k2 : float
        Factor on the rod-seal load [-].
    k3 : float
        Constant share from the seal mounting preload [N] (per cylinder).
    k_tanh : float
        Gain of the tanh transition around v = 0 [s/m]; must be positive.
    """

    k1: float
    k2: float
    k3: float
    k_tanh: float = K_TANH_DEFAULT

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "k3", "k_tanh"):
            val = getattr(self, name)
            if not isinstance(val, (int, float)) or not math.isfinite(val):
                raise ValueError(f"friction coefficient {name}={val!r} must be a finite number")
        if self.k_tanh <= 0:
            raise ValueError(f"friction coefficient k_tanh={self.k_tanh} must be positive")

    def to_dict(self) -> dict[str, float]:
        """Plain dict for a calibration record (TOML table)."""
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, float]) -> FrictionCoefficients:
        """Read from a calibration record; ``k_tanh`` may be omitted (default used).

        Raises
        ------
        ValueError
            On unknown or missing keys, non-numeric or non-finite values.
        """
        known = {"k1", "k2", "k3", "k_tanh"}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown friction coefficient(s) {sorted(unknown)}; expected {sorted(known)}")
        missing = {"k1", "k2", "k3"} - set(data)
        if missing:
            raise ValueError(f"missing friction coefficient(s) {sorted(missing)}")
        try:
            vals = {k: float(v) for k, v in data.items()}
        except (TypeError, ValueError) as exc:
            raise ValueError(f"friction coefficients must be numbers: {dict(data)!r}") from exc
        return cls(**vals)


#: Published friction fit of the thesis, eq. 4.10: F = 0.12 F_sealPiston + 0.07 F_sealRod + 700 N
#: (per cylinder, fitted on the boom and bucket cylinders of the JD 683 NSL), with the tanh
#: transition of eq. 4.11 (k_tanh: :data:`K_TANH_DEFAULT`, our choice). The thesis does not say
#: whether its seal loads were per cylinder or per function; we read them per cylinder (k3 counts
#: once per cylinder). Summed over the two boom cylinders this gives ≈ 37–52 kg of apparent
#: payload on the empty reference loader at 0.01–0.11 m/s, matching the ≈ 40 kg of thesis 5.4
#: (tests/test_static.py); per function it would give half.
THESIS_FRICTION = FrictionCoefficients(k1=0.12, k2=0.07, k3=700.0, k_tanh=K_TANH_DEFAULT)


#: ISO VG 46 mineral hydraulic oil, the common grade of loader circuits: kinematic viscosity at
#: 40 °C and 100 °C [m²/s] (ISO 3448 mid-point; 6.8 mm²/s at 100 °C for a viscosity index ≈ 100).
ISO_VG46 = (46.0e-6, 6.8e-6)

_T0 = 273.15


def walther_viscosity(temperature, nu_40: float = ISO_VG46[0], nu_100: float = ISO_VG46[1]):
    """Kinematic viscosity of a mineral oil at ``temperature`` [K] (Walther, ASTM D341) [m²/s].

    ``log10 log10(ν[mm²/s] + 0.7) = A − B log10(T)`` through the two data-sheet points ν(40 °C)
    and ν(100 °C). Thesis 1.2.4: the line pressure drop depends on the oil temperature through
    the viscosity (eq. A.19: k_D ∝ 1/η).
    """
    w40 = math.log10(math.log10(nu_40 * 1e6 + 0.7))
    w100 = math.log10(math.log10(nu_100 * 1e6 + 0.7))
    t40, t100 = math.log10(_T0 + 40.0), math.log10(_T0 + 100.0)
    b = (w40 - w100) / (t100 - t40)
    a = w40 + b * t40
    w = a - b * np.log10(np.asarray(temperature, dtype=float))
    return (10.0 ** (10.0 ** w) - 0.7) * 1e-6


def viscosity_ratio(temperature, reference: float, nu_40: float = ISO_VG46[0], nu_100: float = ISO_VG46[1]):
    """η(T) / η(T_ref) of the oil (Walther; the density's change, < 1.5 % over 20 K, neglected).

    A NaN temperature (no reading) or one outside −40…150 °C (a broken sensor, a wrong unit) gives
    1: the line drop at the temperature it was calibrated at.
    """
    t = np.asarray(temperature, dtype=float)
    with np.errstate(invalid="ignore"):
        good = np.isfinite(t) & (t > _T0 - 40.0) & (t < _T0 + 150.0)
    r = walther_viscosity(np.where(good, t, reference), nu_40, nu_100) / walther_viscosity(reference, nu_40, nu_100)
    return float(r) if r.ndim == 0 else r


@dataclass(frozen=True)
class LineDrop:
    """Pressure drop in the lines between pressure sensor and cylinder (1.2.4, A.8).

    Per hydraulic function, Δp = R_lam(T) · Q + R_quad · Q·|Q| for the flow Q [m³/s] through the
    line. R_lam = 1/k_D is the laminar throttle of eq. A.19 (Hagen–Poiseuille,
    k_D = π r⁴ / (8 η l)), so it scales with the oil's viscosity: with ``temperature`` set,
    R_lam(T) = R_lam · η(T)/η(temperature) (Walther, :func:`viscosity_ratio`). The quadratic
    (turbulent / orifice) term is not in the thesis, which only states Δp = f(V̇) (1.2.4); it is
    offered for fittings and valves. The A and B lines of a function are assumed equal
    (l_A = l_B, eq. A.20), so for the laminar term Δp_A = α Δp_B.

    ``seal_viscous`` is the part of the seal friction proportional to the stroke velocity,
    F = c · v per function [N s/m]. Like the laminar drop it is odd in v and independent of the
    pressures, so eq. A.26 sees the sum of both; only a second oil temperature tells them apart
    (:class:`~dynweisys.calibration.hydraulic.LineDropCalibration`). It is kept here, with the
    drop it is identified with, and the static model adds it to the friction force.

    A function missing from all mappings has no line drop (the default: off). Note that the
    parameter is the *resistance* 1/k_D, so that 0 means "off"; use :meth:`from_conductance`
    for k_D values as returned by :func:`identify_line_drop`.

    Parameters
    ----------
    laminar : mapping of str to float
        R_lam per function at ``temperature`` [Pa s/m³].
    quadratic : mapping of str to float
        R_quad per function [Pa s²/m⁶].
    seal_viscous : mapping of str to float
        Viscous seal friction c per function [N s/m] (summed over its cylinders).
    temperature : float or None
        Oil temperature [K] at which ``laminar`` holds; None: no temperature correction.
    nu_40, nu_100 : float
        The oil's kinematic viscosity at 40 °C and 100 °C [m²/s] (default ISO VG 46).
    """

    laminar: Mapping[str, float] = field(default_factory=dict)
    quadratic: Mapping[str, float] = field(default_factory=dict)
    seal_viscous: Mapping[str, float] = field(default_factory=dict)
    temperature: float | None = None
    nu_40: float = ISO_VG46[0]
    nu_100: float = ISO_VG46[1]

    def __post_init__(self) -> None:
        for what in ("laminar", "quadratic", "seal_viscous"):
            mp = getattr(self, what)
            for fn, val in mp.items():
                if not isinstance(val, (int, float)) or not math.isfinite(val) or val < 0:
                    raise ValueError(f"line drop {what}[{fn!r}]={val!r} must be a finite number ≥ 0")
            object.__setattr__(self, what, {k: float(v) for k, v in mp.items()})
        if self.temperature is not None:
            t = self.temperature
            if not isinstance(t, (int, float)) or not 200.0 < t < 450.0:
                raise ValueError(f"line drop temperature={t!r} must be an oil temperature in K (200…450)")
            object.__setattr__(self, "temperature", float(t))
        for what in ("nu_40", "nu_100"):
            val = getattr(self, what)
            if not isinstance(val, (int, float)) or not 0 < val < 1e-2:
                raise ValueError(f"line drop {what}={val!r} must be a kinematic viscosity in m²/s")
        if not self.nu_40 > self.nu_100:
            raise ValueError(f"oil viscosity nu_40={self.nu_40} must exceed nu_100={self.nu_100}")

    @classmethod
    def from_conductance(cls, k_d: Mapping[str, float]) -> LineDrop:
        """Laminar line drop from k_D per function [m³/(s Pa)] (eq. A.19); k_D = inf means off.

        Raises
        ------
        ValueError
            If a k_D is not positive.
        """
        lam = {}
        for fn, k in k_d.items():
            k = float(k)
            if not k > 0:
                raise ValueError(f"k_D[{fn!r}]={k} must be positive (inf = no line drop)")
            lam[fn] = 0.0 if math.isinf(k) else 1.0 / k
        return cls(laminar=lam)

    def is_off(self, function: str) -> bool:
        """True if the function has neither line drop nor viscous seal friction."""
        return (self.laminar.get(function, 0.0) == 0.0 and self.quadratic.get(function, 0.0) == 0.0
                and self.seal_viscous.get(function, 0.0) == 0.0)

    def resistance(self, function: str, temperature=None):
        """R_lam [Pa s/m³] at the oil temperature [K] (scalar or array; None or NaN: as calibrated)."""
        r = self.laminar.get(function, 0.0)
        if self.temperature is None or temperature is None or r == 0.0:
            return r
        return r * viscosity_ratio(temperature, self.temperature, self.nu_40, self.nu_100)

    def drop(self, function: str, flow, temperature=None):
        """Signed Δp [Pa] for a flow [m³/s] through the function's line."""
        return line_pressure_drop(flow, self.resistance(function, temperature), self.quadratic.get(function, 0.0))

    def chamber_pressures(self, function: str, p_a_meas, p_b_meas, velocity, area_a: float, area_b: float,
                          temperature=None, min_pressure: float | None = None):
        """Chamber pressures of ``function`` from its sensor pressures (eq. A.22), see
        :func:`chamber_pressures`; ``temperature`` [K] scales the laminar term."""
        return chamber_pressures(p_a_meas, p_b_meas, velocity, area_a, area_b,
                                 self.resistance(function, temperature), self.quadratic.get(function, 0.0),
                                 min_pressure)

    def viscous_force(self, function: str, velocity):
        """Viscous seal friction c · v of ``function`` [N] (sign of v: against the motion, like eq. 4.11)."""
        return self.seal_viscous.get(function, 0.0) * np.asarray(velocity, dtype=float)

    def to_dict(self) -> dict:
        """Plain dict for a calibration record (TOML table)."""
        out: dict = {"laminar": dict(self.laminar), "quadratic": dict(self.quadratic)}
        if self.seal_viscous:
            out["seal_viscous"] = dict(self.seal_viscous)
        if self.temperature is not None:
            out.update(temperature=self.temperature, nu_40=self.nu_40, nu_100=self.nu_100)
        return out

    @classmethod
    def from_dict(cls, data: Mapping) -> LineDrop:
        """Read from a calibration record (keys ``laminar``, ``quadratic``, ``seal_viscous``,
        ``temperature``, ``nu_40``, ``nu_100``; all optional).

        Raises
        ------
        ValueError
            On unknown keys or invalid values.
        """
        maps = ("laminar", "quadratic", "seal_viscous")
        scalars = ("temperature", "nu_40", "nu_100")
        unknown = set(data) - set(maps) - set(scalars)
        if unknown:
            raise ValueError(f"unknown line drop key(s) {sorted(unknown)}; expected {', '.join(maps + scalars)}")
        try:
            kw = {m: {k: float(v) for k, v in dict(data.get(m, {})).items()} for m in maps}
            kw.update({k: float(data[k]) for k in scalars if k in data})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"line drop values must be numbers: {dict(data)!r}") from exc
        return cls(**kw)


# ---------------------------------------------------------------------------------------------
# forces
# ---------------------------------------------------------------------------------------------


def correct_pressures(channels: Mapping, corrections: Mapping | None) -> dict:
    """Pressure channels with the sensors' zero and span corrected: ``(reading − offset) / (1 + gain)``.

    ``corrections`` maps a channel name (``p_boom_a``) to its zero offset [Pa] and
    ``<channel>_gain`` to its relative span error [-] (the ``pressure_offsets`` entry of a
    calibration record; see :class:`~dynweisys.calibration.hydraulic.PressureOffsetCalibration`).
    Channels without an entry pass unchanged; values may be scalars or arrays. With
    ``range_floor`` and ``cavitation_pressure`` (the ``cavitation`` entry,
    :class:`~dynweisys.calibration.cavitation.CavitationCalibration`) a raw reading at the
    sensors' range floor is replaced as :func:`substitute_clipped` says.
    """
    if not corrections:
        return dict(channels)
    out = dict(channels)
    for key, off in corrections.items():
        if key.endswith("_gain") or key in FLOOR_KEYS or key not in out:
            continue
        gain = float(corrections.get(f"{key}_gain", 0.0))
        out[key] = (np.asarray(out[key], dtype=float) - float(off)) / (1.0 + gain)
    if corrections.get("cavitation_pressure") is not None:
        out = substitute_clipped(channels, out, float(corrections.get("range_floor", 0.0)),
                                 float(corrections["cavitation_pressure"]))
    return out


#: Keys of a :func:`correct_pressures` mapping that are no channel offsets: the ``cavitation``
#: entry's range floor and the pressure a reading there stands for.
FLOOR_KEYS = ("range_floor", "cavitation_pressure")


#: Gauge pressure of a perfect vacuum, ≈ −1 bar [Pa]: no chamber pressure lies below it; the
#: lower bound of a cavitation pressure (:class:`~dynweisys.calibration.cavitation.CavitationCalibration`).
VACUUM_GAUGE_PRESSURE = -1.0e5


#: A reading within this of a channel's lowest one is at the sensor's range floor [Pa].
FLOOR_TOLERANCE = 1.0


def range_floor(p, min_share: float = 0.02, min_samples: int = 20, max_floor: float = 1.0e5
                ) -> tuple[float, np.ndarray | None]:
    """The range floor a pressure channel clips at, and where it does.

    A gauge transducer reads its range minimum for every pressure below it (a cavitating rod
    side under a 0–250 bar sensor reads 0 bar). A channel clips when at least ``min_share`` of
    its finite samples, and ``min_samples`` or more, sit at its lowest reading (within
    :data:`FLOOR_TOLERANCE`) and that reading is at most ``max_floor`` [Pa]: a plateau, which a
    smooth signal's minimum is not (a sine of 10 kPa amplitude at 1 rad/s, sampled at 100 Hz,
    has 3 samples within 1 Pa of its minimum). One rule for the calibration that finds the
    floor (:class:`~dynweisys.calibration.cavitation.CavitationCalibration`), the weigher that
    substitutes the readings there (:func:`substitute_clipped`) and the diagnosis' pressure-offset
    signature, in which a reading at the floor carries no offset.

    Returns
    -------
    floor : float
        The channel's lowest finite reading [Pa] (NaN if it has none).
    mask : ndarray of bool or None
        The samples at it, or None when the channel does not clip.
    """
    x = np.asarray(p, dtype=float)
    ok = np.isfinite(x)
    if not ok.any():
        return float("nan"), None
    lo = float(np.min(x[ok]))
    with np.errstate(invalid="ignore"):
        at = ok & (x <= lo + FLOOR_TOLERANCE)
    k = int(np.count_nonzero(at))
    clips = k >= min_share * np.count_nonzero(ok) and k >= min_samples and lo <= max_floor
    return lo, (at if clips else None)


def substitute_clipped(raw: Mapping, corrected: Mapping, floor: float, substitute: float) -> dict:
    """Pressure readings clipped at the bottom of the sensor's range, replaced.

    A gauge transducer reads its range minimum ``floor`` (0 bar for a 0–250 bar type) for
    every pressure below it: a rod chamber that cavitates while a pulling load lowers the boom
    sits near vacuum, −0.9 bar gauge, and reads 0 bar. The zero correction then even moves the
    reading away from the truth (a −0.7 bar offset reads +0.7 bar). Where the *raw* reading is
    at or below ``floor`` (within 1 Pa), the corrected channel takes ``substitute``, the
    chamber pressure it stands for [Pa]
    (:class:`~dynweisys.calibration.cavitation.CavitationCalibration` finds the floor and records
    the oil's cavitation pressure for it).

    Parameters
    ----------
    raw, corrected : mapping
        The channels before and after :func:`correct_pressures` (scalars or arrays).
    floor : float
        The sensors' lower range end, as read [Pa].
    substitute : float
        Pressure [Pa] that a clipped reading stands for (in every ``p_<fn>_<a|b>`` channel).
    """
    out = dict(corrected)
    for key in [k for k in corrected if k.startswith("p_") and k[-2:] in ("_a", "_b")]:
        if key not in raw or key not in out:
            continue
        r = np.asarray(raw[key], dtype=float)
        with np.errstate(invalid="ignore"):
            clipped = r <= floor + FLOOR_TOLERANCE
        if np.ndim(r) == 0:
            if bool(clipped):
                out[key] = float(substitute)
            continue
        if clipped.any():
            out[key] = np.where(clipped, float(substitute), np.asarray(out[key], dtype=float))
    return out


def raw_force(p_a, p_b, area_a: float, area_b: float):
    """Raw cylinder force from the chamber pressures, eq. 4.3.

    Parameters
    ----------
    p_a, p_b : float or ndarray
        Piston-side and rod-side gauge pressure [Pa].
    area_a, area_b : float
        Piston area A_A and rod-side annulus A_B [m²].

    Returns
    -------
    float or ndarray
        F_raw = p_A A_A − p_B A_B [N], positive pushing.

    Notes
    -----
    Eq. 4.3. It equals F_cyl + F_friction (eq. 4.2 with the sign convention of the module
    docstring); the cylinder's own inertia (m a_cyl of eq. 4.1) belongs to the multi-body model.
    """
    return np.asarray(p_a, dtype=float) * area_a - np.asarray(p_b, dtype=float) * area_b + 0.0


def function_raw_force(p_a, p_b, cylinders: Iterable[CylinderSpec]):
    """Raw force of a hydraulic function: eq. 4.3 summed over its cylinders [N].

    Parameters
    ----------
    p_a, p_b : float or ndarray
        Shared piston-side and rod-side gauge pressures of the function [Pa].
    cylinders : iterable of CylinderSpec
        The cylinders of the function (``spec.cylinders_of(function)``).
    """
    cyl = list(cylinders)
    if not cyl:
        raise ValueError("a hydraulic function needs at least one cylinder")
    a_a = sum(c.area_a for c in cyl)
    a_b = sum(c.area_b for c in cyl)
    return raw_force(p_a, p_b, a_a, a_b)


def seal_load_rod(p_b, area_seal_rod: float):
    """Rod-seal load F_sealRod = p_B A_sealRod [N], eq. 4.7.

    Negative gauge pressures (sensor noise around zero) give zero load: a seal is not pulled.

    Parameters
    ----------
    p_b : float or ndarray
        Rod-side gauge pressure [Pa].
    area_seal_rod : float
        A_sealRod = π/4 (D_seal² − D_rod²) [m²].
    """
    return np.maximum(np.asarray(p_b, dtype=float), 0.0) * area_seal_rod


def seal_load_piston(p_a, p_b, area_seal_piston: float):
    """Piston-seal load F_sealPiston = max(p_A, p_B) A_sealPiston [N] (fig. 4.10 rule).

    The symmetric piston seal is pressed against its groove by the higher of the two
    pressures; the groove supports the low-pressure side (thesis 4.1.2.2, fig. 4.10).
    Negative gauge pressures give zero load.

    Parameters
    ----------
    p_a, p_b : float or ndarray
        Piston-side and rod-side gauge pressure [Pa].
    area_seal_piston : float
        A_sealPiston = π/4 (D_piston² − D_seal,inner²) [m²].
    """
    p = np.maximum(np.asarray(p_a, dtype=float), np.asarray(p_b, dtype=float))
    return np.maximum(p, 0.0) * area_seal_piston


def friction_magnitude(p_a, p_b, area_seal_piston: float, area_seal_rod: float,
                       coefficients: FrictionCoefficients = THESIS_FRICTION):
    """Sliding friction magnitude of one cylinder, eq. 4.8 [N].

    Parameters
    ----------
    p_a, p_b : float or ndarray
        Piston-side and rod-side gauge pressure [Pa].
    area_seal_piston, area_seal_rod : float
        Seal areas of eq. 4.7 [m²].
    coefficients : FrictionCoefficients
        k1, k2, k3 (default: the thesis fit eq. 4.10).

    Returns
    -------
    float or ndarray
        k1 F_sealPiston + k2 F_sealRod + k3 [N] (≥ 0 for non-negative coefficients).

    Examples
    --------
    >>> float(friction_magnitude(100e5, 10e5, 1e-3, 5e-4))  # 0.12*10000 + 0.07*500 + 700
    1935.0
    """
    c = coefficients
    return (c.k1 * seal_load_piston(p_a, p_b, area_seal_piston)
            + c.k2 * seal_load_rod(p_b, area_seal_rod) + c.k3)


def friction_force(p_a, p_b, velocity, area_seal_piston: float, area_seal_rod: float,
                   coefficients: FrictionCoefficients = THESIS_FRICTION):
    """Friction force of one cylinder with the tanh transition, eq. 4.11 [N].

    Parameters
    ----------
    p_a, p_b : float or ndarray
        Piston-side and rod-side gauge pressure [Pa].
    velocity : float or ndarray
        Stroke velocity [m/s], positive extending.
    area_seal_piston, area_seal_rod : float
        Seal areas of eq. 4.7 [m²].
    coefficients : FrictionCoefficients
        Model coefficients (default :data:`THESIS_FRICTION`).

    Returns
    -------
    float or ndarray
        F_friction = tanh(k_tanh v) (k1 F_sealPiston + k2 F_sealRod + k3) [N]; it has the sign
        of v, and F_cyl = F_raw − F_friction (module docstring).

    Notes
    -----
    Eq. 4.11 (thesis coefficients eq. 4.10, seal loads eq. 4.7 and fig. 4.10). Stiction and
    viscous friction are not modelled (4.1.2.1).
    """
    v = np.asarray(velocity, dtype=float)
    return np.tanh(coefficients.k_tanh * v) * friction_magnitude(
        p_a, p_b, area_seal_piston, area_seal_rod, coefficients)


def function_friction_force(p_a, p_b, velocity, cylinders: Iterable[CylinderSpec],
                            coefficients: FrictionCoefficients = THESIS_FRICTION):
    """Friction of a hydraulic function: eq. 4.11 summed over its cylinders [N].

    Each cylinder has its own seals (so k3 counts once per cylinder); the cylinders of a
    function share pressures and stroke velocity.
    """
    cyl = list(cylinders)
    if not cyl:
        raise ValueError("a hydraulic function needs at least one cylinder")
    return sum(friction_force(p_a, p_b, velocity, c.area_seal_piston, c.area_seal_rod, coefficients)
               for c in cyl)


# ---------------------------------------------------------------------------------------------
# line pressure drop
# ---------------------------------------------------------------------------------------------


def line_pressure_drop(flow, resistance: float, quadratic: float = 0.0):
    """Signed pressure drop along a hydraulic line [Pa].

    Parameters
    ----------
    flow : float or ndarray
        Volume flow Q through the line [m³/s] (sign: direction of flow).
    resistance : float
        Laminar resistance R_lam = 1/k_D [Pa s/m³] (eq. A.19: Q = k_D Δp).
    quadratic : float
        Turbulent/orifice coefficient R_quad [Pa s²/m⁶] (not in the thesis; see
        :class:`LineDrop`).

    Returns
    -------
    float or ndarray
        Δp = R_lam Q + R_quad Q |Q| [Pa], with the sign of Q.
    """
    q = np.asarray(flow, dtype=float)
    return resistance * q + quadratic * q * np.abs(q)


def chamber_pressures(p_a_meas, p_b_meas, velocity, area_a: float, area_b: float,
                      resistance: float, quadratic: float = 0.0, min_pressure: float | None = None):
    """Chamber pressures from the sensor pressures, correcting the line drop, eq. A.22.

    Parameters
    ----------
    p_a_meas, p_b_meas : float or ndarray
        Gauge pressures at the sensors [Pa].
    velocity : float or ndarray
        Stroke velocity [m/s], positive extending.
    area_a, area_b : float
        Areas whose flow passes the line [m²]: the sums over the function's cylinders if they
        share the line.
    resistance, quadratic : float
        Line coefficients, see :func:`line_pressure_drop` (same for the A and B lines, A.20).
    min_pressure : float, optional
        The oil's cavitation pressure [Pa]: no chamber goes below it. A sensor reading at the
        range floor stands for a chamber at this pressure (:func:`substitute_clipped`); the drop
        of the line that fills it must not take it lower.

    Returns
    -------
    (p_a, p_b) : tuple of float or ndarray
        p_A = p_A,meas − Δp_A(A_A v), p_B = p_B,meas + Δp_B(A_B v) [Pa]; for the laminar term
        Δp_A = α Δp_B (eq. A.20); at least ``min_pressure``.

    Notes
    -----
    Eqs. 1.4, A.18, A.20, A.22. With ``resistance = quadratic = 0`` the pressures pass through.
    """
    v = np.asarray(velocity, dtype=float)
    dp_a = line_pressure_drop(area_a * v, resistance, quadratic)
    dp_b = line_pressure_drop(area_b * v, resistance, quadratic)
    p_a, p_b = np.asarray(p_a_meas, dtype=float) - dp_a, np.asarray(p_b_meas, dtype=float) + dp_b
    if min_pressure is not None:    # np.maximum keeps NaN
        p_a, p_b = np.maximum(p_a, min_pressure), np.maximum(p_b, min_pressure)
    return p_a, p_b


def identify_line_drop(pA_slow, pB_slow, pA_fast, pB_fast, alpha: float, v_fast: float,
                       area_b: float, v_slow: float = 0.0) -> tuple[float, float]:
    """Identify the laminar line drop from a slow and a fast lift with unchanged payload, eq. A.26.

    Parameters
    ----------
    pA_slow, pB_slow : float or array_like
        Sensor pressures of the slow lift at the comparison position(s) [Pa]; arrays (samples
        at matching positions) are averaged, NaNs ignored.
    pA_fast, pB_fast : float or array_like
        Sensor pressures of the fast lift at the same position(s) [Pa].
    alpha : float
        Cylinder ratio α = A_A / A_B [-] (eq. A.17).
    v_fast : float
        Stroke velocity of the fast lift [m/s] (≠ v_slow).
    area_b : float
        Rod-side area whose flow passes the line [m²] (sum over the function's cylinders if
        they share the line).
    v_slow : float
        Stroke velocity of the slow lift [m/s]. The thesis neglects the slow lift's drop
        (eq. A.21, v_slow = 0, the default); with v_slow given, the laminar model's drop at
        v_slow is accounted for, and Δp_B is that of the fast lift.

    Returns
    -------
    (dp_b, k_d) : tuple of float
        Δp_B of the fast lift [Pa] (eq. A.26) and the line conductance k_D = Q_B/Δp_B
        [m³/(s Pa)] (eqs. A.19, A.20); ``k_d`` is inf if no drop is seen (dp_b = 0).

    Raises
    ------
    ValueError
        If an input is not finite, alpha or area_b not positive, or v_fast == v_slow.

    Notes
    -----
    Eq. A.26: Δp_B = [α (p_A,meas2 − p_A,meas1) − (p_B,meas2 − p_B,meas1)] / (α² + 1), which
    assumes equal friction in both lifts (A.24) and Δp_A = α Δp_B (A.20). With a non-zero
    slow velocity the numerator equals (α² + 1) A_B (v_fast − v_slow) / k_D.

    Examples
    --------
    >>> dp_b, k_d = identify_line_drop(100e5, 5e5, 100e5 + 2*3e5, 5e5 - 3e5, alpha=2.0,
    ...                                v_fast=0.1, area_b=1e-3)
    >>> round(dp_b), f"{k_d:.3e}"
    (300000, '3.333e-10')
    """
    vals = []
    for x in (pA_slow, pB_slow, pA_fast, pB_fast):
        arr = np.asarray(x, dtype=float)
        vals.append(float(np.nanmean(arr)) if np.isfinite(arr).any() else math.nan)
    for name, x in zip(("pA_slow", "pB_slow", "pA_fast", "pB_fast", "alpha", "v_fast", "area_b", "v_slow"),
                       (*vals, alpha, v_fast, area_b, v_slow), strict=True):
        if not math.isfinite(x):
            raise ValueError(f"identify_line_drop: {name}={x} is not finite")
    if alpha <= 0 or area_b <= 0:
        raise ValueError(f"identify_line_drop: alpha={alpha} and area_b={area_b} must be positive")
    if v_fast == v_slow:
        raise ValueError("identify_line_drop: v_fast must differ from v_slow")
    pa1, pb1, pa2, pb2 = vals
    num = alpha * (pa2 - pa1) - (pb2 - pb1)
    ddp_b = num / (alpha**2 + 1.0)  # Δp_B,fast − Δp_B,slow (eq. A.26 for v_slow = 0)
    if ddp_b == 0.0:
        return 0.0, math.inf
    k_d = area_b * (v_fast - v_slow) / ddp_b
    return area_b * v_fast / k_d, k_d


# ---------------------------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------------------------


def end_stroke(stroke, stroke_min: float, stroke_max: float,
               margin: float = DEFAULT_END_STROKE_MARGIN):
    """True where a cylinder is within ``margin`` of an end stop (thesis 4.1.1, fig. 4.4).

    Parameters
    ----------
    stroke : float or ndarray
        Pin-to-pin length [m].
    stroke_min, stroke_max : float
        End-stop lengths [m].
    margin : float
        Distance to an end stop counted as "at the end stroke" [m] (≥ 0).

    Returns
    -------
    bool or ndarray of bool
        True = force not measurable by pressures. Non-finite strokes give False (they are a
        position problem, flagged as ``POSITION_UNKNOWN`` by the caller).
    """
    if not margin >= 0:
        raise ValueError(f"end-stroke margin={margin} must be ≥ 0")
    s = np.asarray(stroke, dtype=float)
    with np.errstate(invalid="ignore"):
        res = (s <= stroke_min + margin) | (s >= stroke_max - margin)
    return bool(res) if res.ndim == 0 else res


def pressure_flags(p, pressure_range: tuple[float, float] = DEFAULT_PRESSURE_RANGE):
    """Flags for a pressure signal: ``PRESSURE_MISSING`` (None/NaN/inf) or ``PRESSURE_RANGE``.

    Parameters
    ----------
    p : float, None or array_like
        Gauge pressure [Pa]; None counts as missing.
    pressure_range : (float, float)
        Accepted (min, max) gauge pressure [Pa], inclusive.

    Returns
    -------
    int or ndarray of int64
        :class:`SampleFlag` bits per sample.
    """
    lo, hi = pressure_range
    arr = np.asarray(np.nan if p is None else p, dtype=float)
    fin = np.isfinite(arr)
    with np.errstate(invalid="ignore"):
        out_of_range = fin & ((arr < lo) | (arr > hi))
    flags = np.where(~fin, int(SampleFlag.PRESSURE_MISSING), 0) | np.where(
        out_of_range, int(SampleFlag.PRESSURE_RANGE), 0)
    flags = flags.astype(np.int64)
    return int(flags) if flags.ndim == 0 else flags


def velocity_flags(v):
    """``VELOCITY_INVALID`` where a stroke velocity is None, NaN or inf.

    Parameters
    ----------
    v : float, None or array_like
        Stroke velocity [m/s].

    Returns
    -------
    int or ndarray of int64
        :class:`SampleFlag` bits per sample.
    """
    arr = np.asarray(np.nan if v is None else v, dtype=float)
    flags = np.where(np.isfinite(arr), 0, int(SampleFlag.VELOCITY_INVALID)).astype(np.int64)
    return int(flags) if flags.ndim == 0 else flags

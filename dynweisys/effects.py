"""The effects registry: every unmodelled effect once, for plant, estimator and diagnosis.

DESIGN §7: each effect the estimator's model leaves out exists three times — as a switch in the
plant simulator, as an optional correction in the estimator (fitted from recordings) and as a
candidate in the sim-to-real gap diagnosis (with the signature by which it shows in the
residuals). This module is the one list that ties them together. Adding an effect means adding
one :class:`Effect` here and one field group to :class:`dynweisys.sim.effects.PlantEffects`;
the tests check that both lists match.

This module is on the estimator's side of the wall: it never imports :mod:`dynweisys.sim`.
Plant parameters are named by strings (``"<group>.<field>"`` of ``PlantEffects``).

API summary
-----------
``PlantParameter(name, default, low, high, unit, distribution="uniform", description="")``
    One plant parameter an effect switches on: realistic default magnitude and the range for
    random draws.
``Effect(name, description, thesis_reference, category, plant_group, parameters, requires=(),
correction=None, signature=None)``
    ``.plant_switch`` → ``"<plant_group>.enabled"``; ``.parameter(name)``.
``EFFECTS : dict[str, Effect]``
    The registry (insertion order = presentation order).
``CATEGORIES``
    Allowed categories.
``effect_names(category=None)``, ``get_effect(name)``
    Look-ups.
``register_correction(name, factory)``, ``register_signature(name, function)``
    Fill the two slots that later issues provide (estimator correction factory; regressor
    columns from recording-derived quantities, ``signature(quantities) -> ndarray (n, k)``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

__all__ = [
    "CATEGORIES",
    "PlantParameter",
    "Effect",
    "EFFECTS",
    "effect_names",
    "get_effect",
    "register_correction",
    "register_signature",
]

CATEGORIES = ("friction", "hydraulics", "sensors", "mechanics", "payload")
_DISTRIBUTIONS = ("uniform", "loguniform")


@dataclass(frozen=True)
class PlantParameter:
    """A plant parameter that an effect turns on.

    Parameters
    ----------
    name : str
        ``"<group>.<field>"`` in :class:`dynweisys.sim.effects.PlantEffects`.
    default : float
        Realistic magnitude used when the effect is switched on without a draw (SI).
    low, high : float
        Range for random draws (SI), ``low <= default <= high``.
    unit : str
        SI unit of the value (``"m"``, ``"Pa"``, ``"-"``, …).
    distribution : str
        ``"uniform"`` or ``"loguniform"`` (for quantities spanning decades).
    description : str
        What the value means.
    severity : {1, -1}
        Which end of the range makes the effect stronger (``-1``: the low end, e.g. a wider
        line drops less pressure). A draw "stronger than the default" goes that way.
    """

    name: str
    default: float
    low: float
    high: float
    unit: str
    distribution: str = "uniform"
    description: str = ""
    severity: int = 1

    def __post_init__(self):
        if "." not in self.name:
            raise ValueError(f"plant parameter {self.name!r} must be '<group>.<field>'")
        if not self.low <= self.default <= self.high:
            raise ValueError(f"{self.name}: default {self.default} not in [{self.low}, {self.high}]")
        if self.distribution not in _DISTRIBUTIONS:
            raise ValueError(f"{self.name}: unknown distribution {self.distribution!r}")
        if self.severity not in (1, -1):
            raise ValueError(f"{self.name}: severity must be 1 or -1, got {self.severity!r}")
        if self.distribution == "loguniform" and self.low <= 0:
            raise ValueError(f"{self.name}: a log-uniform range needs low > 0")

    @property
    def group(self) -> str:
        """The ``PlantEffects`` field group."""
        return self.name.split(".", 1)[0]

    @property
    def field(self) -> str:
        """The field inside the group."""
        return self.name.split(".", 1)[1]


@dataclass(frozen=True)
class Effect:
    """One unmodelled effect (DESIGN §7).

    Parameters
    ----------
    name : str
        Registry key (snake_case).
    description : str
        What the effect is physically and how it falsifies the payload.
    thesis_reference : str
        Where the thesis discusses it (sections, equations).
    category : str
        One of :data:`CATEGORIES`.
    plant_group : str
        Field of ``PlantEffects`` holding the switch (``enabled``) and the parameters.
    parameters : tuple of PlantParameter
        The magnitudes the switch turns on.
    requires : tuple of str
        Effects this one modifies (a variant is only active with its base effect on).
    correction : callable or None
        Estimator correction factory ``correction(**fitted_parameters) -> correction object``;
        filled by the estimator issues (None until then).
    signature : callable or None
        ``signature(quantities: Mapping[str, ndarray]) -> ndarray (n_samples, k)``: regressor
        columns by which the effect shows in the torque/payload residuals, from
        recording-derived quantities; filled by the gap-diagnosis issue (None until then).
    """

    name: str
    description: str
    thesis_reference: str
    category: str
    plant_group: str
    parameters: tuple[PlantParameter, ...]
    requires: tuple[str, ...] = ()
    correction: Callable | None = None
    signature: Callable | None = None

    def __post_init__(self):
        if self.category not in CATEGORIES:
            raise ValueError(f"effect {self.name!r}: unknown category {self.category!r}")
        for p in self.parameters:
            if p.group != self.plant_group:
                raise ValueError(f"effect {self.name!r}: parameter {p.name!r} is not in group "
                                 f"{self.plant_group!r}")

    @property
    def plant_switch(self) -> str:
        """Name of the plant switch, ``"<plant_group>.enabled"``."""
        return f"{self.plant_group}.enabled"

    def parameter(self, name: str) -> PlantParameter:
        """A parameter by its field name or full ``"<group>.<field>"`` name."""
        for p in self.parameters:
            if name in (p.name, p.field):
                return p
        raise KeyError(f"effect {self.name!r} has no plant parameter {name!r}")


def _p(name, default, low, high, unit, description, distribution="uniform", severity=1) -> PlantParameter:
    return PlantParameter(name, default, low, high, unit, distribution, description, severity)


_DEG = math.pi / 180.0

_LIST = [
    # ------------------------------------------------------------------ friction
    Effect(
        "seal_friction",
        "Cylinder seal friction: LuGre with pre-sliding, Coulomb level proportional to the seal "
        "loads (eq. 4.8 at the magnitudes of the fit eq. 4.10) plus a viscous term. Raises the "
        "raw cylinder force on up movements and lowers it on down movements.",
        "2.9.1, 2.9.4.2 (eqs. 2.37-2.41), 4.1.2 (eqs. 4.5-4.11), 5.4",
        "friction", "seal_friction",
        (_p("seal_friction.scale", 1.0, 0.6, 1.5, "-", "multiplier on the eq. 4.10 levels"),
         _p("seal_friction.viscous", 2000.0, 0.0, 6000.0, "N s/m", "viscous coefficient B"),
         _p("seal_friction.bristle_stiffness", 4.0e7, 1.0e7, 1.0e8, "N/m", "LuGre σ0",
            "loguniform")),
    ),
    Effect(
        "stribeck",
        "Stribeck hump of the seal friction: stiction above Coulomb at low speed (eq. 2.35), "
        "felt at start/stop and on slow movements.",
        "2.9.4.1 (eq. 2.35), fig. 2.23, 4.1.2.1",
        "friction", "stribeck",
        (_p("stribeck.stiction_ratio", 1.3, 1.05, 1.8, "-", "F_S / F_C"),
         _p("stribeck.stribeck_velocity", 0.005, 0.002, 0.015, "m/s", "ẋ_stribeck")),
        requires=("seal_friction",),
    ),
    Effect(
        "asymmetric_rod_seal",
        "The rod seal is built asymmetrically: its friction differs between extension and "
        "retraction; the estimator's model treats it symmetrically.",
        "4.1.2.2",
        "friction", "asymmetric_rod_seal",
        (_p("asymmetric_rod_seal.rod_asymmetry", 0.3, -0.6, 0.6, "-",
            "k_rod (1 ± a) for extension / retraction"),),
        requires=("seal_friction",),
    ),
    Effect(
        "bearing_friction",
        "Coulomb friction of the grease-lubricated slide bearings at the joints and pins, "
        "TQ = μ F_N D/2; ≈10 % of the total friction at J1.",
        "2.9.3, A.9 (eqs. A.27, A.28: μ = 0.105, D = 35 mm), A.10",
        "friction", "bearing_friction",
        (_p("bearing_friction.mu", 0.105, 0.06, 0.16, "-", "μ_bearing"),),
    ),
    Effect(
        "standstill_settling",
        "At standstill the pressures decay slowly (valve leakage, dp/dt = f(T, p)) while the "
        "seals take up load by pre-sliding, and the stiction settles with dwell time; the "
        "cylinder force measured by pressures drifts with no measurable motion.",
        "A.6 (eq. A.15), 4.1.2.1",
        "hydraulics", "standstill_settling",
        (_p("standstill_settling.valve_leakage", 2.0e-15, 2.0e-16, 2.0e-14, "m^3/(s Pa)",
            "spool-clearance leakage of each work port to tank", "loguniform"),
         _p("standstill_settling.settle_gain", 0.3, 0.0, 0.8, "-",
            "relative stiction increase after a long dwell"),
         _p("standstill_settling.settle_time", 30.0, 5.0, 120.0, "s", "settling time constant")),
    ),
    # ---------------------------------------------------------------- hydraulics
    Effect(
        "line_pressure_drop",
        "Laminar pressure drop in the line between pressure sensor and cylinder, Δp = Q/k_D: "
        "the sensor reads high on the inflow side and low on the outflow side "
        "(bracket term Δp_A α + Δp_B of eq. 1.5).",
        "1.2.4 (eqs. 1.4, 1.5), 2.5, A.8 (eqs. A.17-A.26)",
        "hydraulics", "line_pressure_drop",
        (_p("line_pressure_drop.sensor_line_length", 1.0, 0.2, 3.0, "m", "sensor → port length l"),
         _p("line_pressure_drop.sensor_line_diameter", 0.010, 0.008, 0.013, "m", "inner diameter 2r",
            severity=-1)),
    ),
    Effect(
        "oil_temperature",
        "Oil temperature away from the warm reference: viscosity changes the line pressure drop "
        "and the leakage (and with it the settling rate).",
        "1.2.4, 1.3, A.6",
        "hydraulics", "oil_temperature",
        (_p("oil_temperature.temperature", 303.15, 273.15 + 5.0, 273.15 + 80.0, "K",
            "oil temperature (off: the 50 °C reference)"),),
    ),
    # ------------------------------------------------------------------- sensors
    Effect(
        "imu_bias",
        "Constant offsets of the IMU accelerometers and gyros (per unit and axis); falsify the "
        "position detection (angles from gravity) and the accelerations fed to the dynamics.",
        "3.6, 3.7.1 (δ1 gyro offset), 6",
        "sensors", "imu_bias",
        (_p("imu_bias.accel_bias", 0.05, 0.0, 0.2, "m/s^2", "std of the accelerometer bias"),
         _p("imu_bias.gyro_bias", 2.0e-3, 0.0, 1.0e-2, "rad/s", "std of the gyro bias")),
    ),
    Effect(
        "imu_scale",
        "Per-axis scale errors of the IMUs; the thesis saw ≈4 % deviation from gravity at "
        "standstill.",
        "3.6, 6 (≈4 %)",
        "sensors", "imu_scale",
        (_p("imu_scale.scale", 0.04, 0.0, 0.06, "-", "scale errors drawn uniform in ±scale"),),
    ),
    Effect(
        "imu_misalignment",
        "Mounting misalignment of the IMUs: an error of the mounting angle about y (eq. 3.4) and "
        "small tilts about x and z.",
        "3.5 (eqs. 3.3, 3.4), Table A.4",
        "sensors", "imu_misalignment",
        (_p("imu_misalignment.mount_angle_error", 1.0 * _DEG, 0.0, 3.0 * _DEG, "rad",
            "std of the mounting-angle error about y"),
         _p("imu_misalignment.tilt_error", 0.5 * _DEG, 0.0, 2.0 * _DEG, "rad",
            "std of the tilts about x and z")),
    ),
    Effect(
        "imu_noise",
        "White noise on the IMU outputs (amplified in the derived angular acceleration).",
        "2.5, 3.7",
        "sensors", "imu_noise",
        (_p("imu_noise.accel_noise", 0.03, 0.005, 0.15, "m/s^2", "std per sample"),
         _p("imu_noise.gyro_noise", 2.0e-3, 2.0e-4, 1.0e-2, "rad/s", "std per sample", "loguniform")),
    ),
    Effect(
        "sensor_time_lag",
        "The CAN IMUs deliver later than the analog pressure sensors; unsynchronised, "
        "accelerations and pressures do not match in dynamic phases.",
        "2.5",
        "sensors", "sensor_time_lag",
        (_p("sensor_time_lag.imu_delay", 0.02, 0.0, 0.06, "s", "IMU delay against the pressures"),),
    ),
    Effect(
        "pressure_sensor_errors",
        "Pressure transducer offset, span error and noise (0.25 % class), ADC quantisation.",
        "2.5, 1.2.2",
        "sensors", "pressure_sensor_errors",
        (_p("pressure_sensor_errors.noise", 0.1e5, 0.0, 0.5e5, "Pa", "std per sample"),
         _p("pressure_sensor_errors.offset", 0.3e5, 0.0, 1.5e5, "Pa", "std of the zero offset"),
         _p("pressure_sensor_errors.gain_error", 0.0025, 0.0, 0.01, "-", "std of the span error")),
    ),
    # ----------------------------------------------------------------- mechanics
    Effect(
        "extra_boom_mass",
        "A part mounted to the boom after the model was made (the thesis' additional valve): "
        "shifts the boom's mass and CoG and falsifies the payload.",
        "Abstract, 1.3, 4.2.2.2",
        "mechanics", "extra_boom_mass",
        (_p("extra_boom_mass.mass", 30.0, 5.0, 80.0, "kg", "extra mass"),
         _p("extra_boom_mass.x", 1.5, 0.3, 2.6, "m", "position along the boom, x in K3"),
         _p("extra_boom_mass.z", 0.35, 0.0, 0.5, "m", "position above the chord, z in K3")),
    ),
    Effect(
        "inertia_error",
        "Manufacturing tolerances: the built parts' masses, CoGs and inertias differ from the "
        "machine description.",
        "4.2.2.2, 4.6, 1.3",
        "mechanics", "inertia_error",
        (_p("inertia_error.mass_tolerance", 0.03, 0.0, 0.08, "-", "relative mass spread (uniform ±)"),
         _p("inertia_error.cog_tolerance", 0.02, 0.0, 0.05, "m", "CoG spread per axis (uniform ±)"),
         _p("inertia_error.inertia_tolerance", 0.10, 0.0, 0.3, "-", "relative inertia spread")),
    ),
    Effect(
        "hose_forces",
        "Bending forces of the hoses that follow the loader: joint torques at J1 and J2 that "
        "grow with the deflection from the hoses' neutral pose.",
        "4.5.2.3",
        "mechanics", "hose_forces",
        (_p("hose_forces.j1_stiffness", 100.0, 0.0, 400.0, "N m/rad", "torque per rad at J1"),
         _p("hose_forces.j2_stiffness", 30.0, 0.0, 150.0, "N m/rad", "torque per rad at J2")),
    ),
    Effect(
        "oil_mass",
        "The oil in the cylinders: its mass changes with the strokes and moves with barrel and "
        "rod (drained before the parts were weighed).",
        "4.5.2.2, 4.6.1",
        "mechanics", "oil_mass",
        (_p("oil_mass.density", 870.0, 850.0, 890.0, "kg/m^3", "oil density"),),
    ),
    Effect(
        "elastic_deflection",
        "Elastic deflection of boom and tool carrier under load: the real geometry (and the IMU "
        "angles) differ from the rigid model by a load-dependent amount.",
        "4.5.2.4, 2.2",
        "mechanics", "elastic_deflection",
        (_p("elastic_deflection.boom_stiffness", 1.5e7, 5.0e6, 5.0e7, "N m/rad",
            "bending stiffness of the boom as a rotational spring", "loguniform"),
         _p("elastic_deflection.tool_carrier_stiffness", 1.0e7, 3.0e6, 3.0e7, "N m/rad",
            "compliance of the tool carrier pins", "loguniform"),
         _p("elastic_deflection.damping_ratio", 0.05, 0.01, 0.2, "-", "modal damping ratio")),
    ),
    # ------------------------------------------------------------------- payload
    Effect(
        "swinging_payload",
        "A load hanging from the tool (bale, big bag) swings: its inertial forces are not those "
        "of a rigid payload at the assumed point.",
        "4.2.2.1, 5.3",
        "payload", "swinging_payload",
        (_p("swinging_payload.swing_length", 0.8, 0.2, 1.5, "m", "hinge → load CoG distance"),
         _p("swinging_payload.swing_damping", 50.0, 0.0, 500.0, "N m s/rad", "hinge damping")),
    ),
]

#: The registry: effect name → :class:`Effect`.
EFFECTS: dict[str, Effect] = {e.name: e for e in _LIST}


def effect_names(category: str | None = None) -> list[str]:
    """Names of the registered effects (of one category if given)."""
    if category is not None and category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; one of {CATEGORIES}")
    return [n for n, e in EFFECTS.items() if category is None or e.category == category]


def get_effect(name: str) -> Effect:
    """The effect called ``name``; ``KeyError`` lists the known names."""
    try:
        return EFFECTS[name]
    except KeyError:
        raise KeyError(f"no effect {name!r}; known: {', '.join(EFFECTS)}") from None


def register_correction(name: str, factory: Callable) -> Effect:
    """Fill the estimator-correction slot of an effect (returns the updated entry)."""
    EFFECTS[name] = replace(get_effect(name), correction=factory)
    return EFFECTS[name]


def register_signature(name: str, function: Callable) -> Effect:
    """Fill the diagnosis-signature slot of an effect (returns the updated entry)."""
    EFFECTS[name] = replace(get_effect(name), signature=function)
    return EFFECTS[name]

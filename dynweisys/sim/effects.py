"""Plant effect switches: ``PlantEffects``, one field group per effect of the registry.

The plant side of :mod:`dynweisys.effects` (DESIGN §7). Every group is a frozen dataclass with
``enabled`` (default ``False``) and the magnitudes the effect uses when on; the defaults are the
registry's realistic magnitudes and :meth:`PlantEffects.draw` draws them from the registry's
ranges. The tests check that the registry and this dataclass name the same groups and fields.

API summary
-----------
``PlantEffects()``
    All effects off (an ideal plant). Groups: one per name in ``dynweisys.effects.EFFECTS``.
``PlantEffects.realistic()``
    Every effect on at its default magnitude except ``swinging_payload`` (a scenario choice).
``PlantEffects.enable(*names, **group_overrides)`` / ``.disable(*names)``
    Copies with effects switched.
``PlantEffects.draw(rng, names=None)``
    Switch ``names`` (default: those already on) on with magnitudes drawn from the registry.
``.enabled_effects()``, ``.is_on(name)``, ``.to_dict()``
``.seal_friction_params()``, ``.bearing_friction_params()``, ``.valve_params(base)``,
``.line_params(base)``, ``.oil_temperature_k()``, ``.imu_params(rng, base)``,
``.pressure_sensor_params(rng, base)``, ``.as_built_kwargs()``, ``.plant_settings()``
    Component parameters for the plant (:mod:`.hydraulics`, :mod:`.friction`, :mod:`.sensors`,
    the mechanics' ``AsBuilt``); ``plant_settings()`` is a flat dict in the plant's key names.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from ..effects import EFFECTS, get_effect
from .friction import BearingFrictionParams, SealFrictionParams
from .hydraulics import LineParams, OilParams, ValveParams
from .sensors import ImuParams, PressureSensorParams

__all__ = [
    "SealFrictionEffect",
    "StribeckEffect",
    "AsymmetricRodSealEffect",
    "BearingFrictionEffect",
    "StandstillSettlingEffect",
    "LinePressureDropEffect",
    "OilTemperatureEffect",
    "ImuBiasEffect",
    "ImuScaleEffect",
    "ImuMisalignmentEffect",
    "ImuNoiseEffect",
    "SensorTimeLagEffect",
    "PressureSensorErrorsEffect",
    "ExtraBoomMassEffect",
    "InertiaErrorEffect",
    "HoseForcesEffect",
    "OilMassEffect",
    "ElasticDeflectionEffect",
    "SwingingPayloadEffect",
    "PlantEffects",
]

_DEG = math.pi / 180.0
_REFERENCE_TEMPERATURE = OilParams().reference_temperature


@dataclass(frozen=True)
class SealFrictionEffect:
    """LuGre seal friction (eq. 4.10 levels × ``scale``, viscous B [N s/m], σ0 [N/m])."""

    enabled: bool = False
    scale: float = 1.0
    viscous: float = 2000.0
    bristle_stiffness: float = 4.0e7


@dataclass(frozen=True)
class StribeckEffect:
    """Stribeck hump: F_S/F_C [-] and ẋ_stribeck [m/s] (off: F_S = F_C)."""

    enabled: bool = False
    stiction_ratio: float = 1.3
    stribeck_velocity: float = 0.005


@dataclass(frozen=True)
class AsymmetricRodSealEffect:
    """Rod seal k_rod (1 ± a) for extension/retraction [-]."""

    enabled: bool = False
    rod_asymmetry: float = 0.3


@dataclass(frozen=True)
class BearingFrictionEffect:
    """Bearing Coulomb coefficient μ [-] (A.9; D = 35 mm from the friction module)."""

    enabled: bool = False
    mu: float = 0.105


@dataclass(frozen=True)
class StandstillSettlingEffect:
    """Valve leakage [m³/(s Pa)], stiction settling gain [-] and time constant [s] (A.6)."""

    enabled: bool = False
    valve_leakage: float = 2.0e-15
    settle_gain: float = 0.3
    settle_time: float = 30.0


@dataclass(frozen=True)
class LinePressureDropEffect:
    """Sensor → cylinder-port line: length l [m], inner diameter 2r [m] (eq. A.19)."""

    enabled: bool = False
    sensor_line_length: float = 1.0
    sensor_line_diameter: float = 0.010


@dataclass(frozen=True)
class OilTemperatureEffect:
    """Oil temperature [K] (off: the hydraulics' 50 °C reference)."""

    enabled: bool = False
    temperature: float = 303.15


@dataclass(frozen=True)
class ImuBiasEffect:
    """Std of the accelerometer [m/s²] and gyro [rad/s] biases, drawn per IMU and axis."""

    enabled: bool = False
    accel_bias: float = 0.05
    gyro_bias: float = 2.0e-3


@dataclass(frozen=True)
class ImuScaleEffect:
    """Scale errors drawn uniform in ±``scale`` per IMU and axis [-] (thesis ≈4 %)."""

    enabled: bool = False
    scale: float = 0.04


@dataclass(frozen=True)
class ImuMisalignmentEffect:
    """Std of the mounting-angle error about y and of the x/z tilts [rad]."""

    enabled: bool = False
    mount_angle_error: float = 1.0 * _DEG
    tilt_error: float = 0.5 * _DEG


@dataclass(frozen=True)
class ImuNoiseEffect:
    """White noise std per sample: accelerometers [m/s²], gyros [rad/s]."""

    enabled: bool = False
    accel_noise: float = 0.03
    gyro_noise: float = 2.0e-3


@dataclass(frozen=True)
class SensorTimeLagEffect:
    """Delay of the CAN IMUs against the analog pressures [s] (2.5)."""

    enabled: bool = False
    imu_delay: float = 0.02


@dataclass(frozen=True)
class PressureSensorErrorsEffect:
    """Noise std [Pa], std of offset [Pa] and span error [-] of each pressure sensor."""

    enabled: bool = False
    noise: float = 0.1e5
    offset: float = 0.3e5
    gain_error: float = 0.0025


@dataclass(frozen=True)
class ExtraBoomMassEffect:
    """Extra mass on the boom [kg] at (x, 0, z) in K3 [m] (the thesis' additional valve)."""

    enabled: bool = False
    mass: float = 30.0
    x: float = 1.5
    z: float = 0.35


@dataclass(frozen=True)
class InertiaErrorEffect:
    """As-built spread: relative mass [-], CoG per axis [m], relative inertia [-] (uniform ±)."""

    enabled: bool = False
    mass_tolerance: float = 0.03
    cog_tolerance: float = 0.02
    inertia_tolerance: float = 0.10


@dataclass(frozen=True)
class HoseForcesEffect:
    """Hose bending as joint springs about the assembly pose: J1, J2 [N m/rad] (4.5.2.3)."""

    enabled: bool = False
    j1_stiffness: float = 100.0
    j2_stiffness: float = 30.0


@dataclass(frozen=True)
class OilMassEffect:
    """Oil in the cylinders moves with barrel and rod; density [kg/m³] (4.5.2.2)."""

    enabled: bool = False
    density: float = 870.0


@dataclass(frozen=True)
class ElasticDeflectionEffect:
    """Boom bending and tool-carrier pin compliance as rotational springs [N m/rad], damping [-]."""

    enabled: bool = False
    boom_stiffness: float = 1.5e7
    tool_carrier_stiffness: float = 1.0e7
    damping_ratio: float = 0.05


@dataclass(frozen=True)
class SwingingPayloadEffect:
    """A hanging load: hinge → CoG length [m], hinge damping [N m s/rad]."""

    enabled: bool = False
    swing_length: float = 0.8
    swing_damping: float = 50.0


def _draw_value(rng: np.random.Generator, p) -> float:
    if p.low == p.high:
        return float(p.low)
    if p.distribution == "loguniform":
        return float(math.exp(rng.uniform(math.log(p.low), math.log(p.high))))
    return float(rng.uniform(p.low, p.high))


@dataclass(frozen=True)
class PlantEffects:
    """The plant's effect switches, one group per registered effect, all off by default.

    Examples
    --------
    >>> fx = PlantEffects().enable("seal_friction", "line_pressure_drop")
    >>> fx.enabled_effects()
    ['seal_friction', 'line_pressure_drop']
    >>> fx.seal_friction_params().stiction_ratio   # no Stribeck hump unless "stribeck" is on
    1.0
    """

    seal_friction: SealFrictionEffect = field(default_factory=SealFrictionEffect)
    stribeck: StribeckEffect = field(default_factory=StribeckEffect)
    asymmetric_rod_seal: AsymmetricRodSealEffect = field(default_factory=AsymmetricRodSealEffect)
    bearing_friction: BearingFrictionEffect = field(default_factory=BearingFrictionEffect)
    standstill_settling: StandstillSettlingEffect = field(default_factory=StandstillSettlingEffect)
    line_pressure_drop: LinePressureDropEffect = field(default_factory=LinePressureDropEffect)
    oil_temperature: OilTemperatureEffect = field(default_factory=OilTemperatureEffect)
    imu_bias: ImuBiasEffect = field(default_factory=ImuBiasEffect)
    imu_scale: ImuScaleEffect = field(default_factory=ImuScaleEffect)
    imu_misalignment: ImuMisalignmentEffect = field(default_factory=ImuMisalignmentEffect)
    imu_noise: ImuNoiseEffect = field(default_factory=ImuNoiseEffect)
    sensor_time_lag: SensorTimeLagEffect = field(default_factory=SensorTimeLagEffect)
    pressure_sensor_errors: PressureSensorErrorsEffect = field(default_factory=PressureSensorErrorsEffect)
    extra_boom_mass: ExtraBoomMassEffect = field(default_factory=ExtraBoomMassEffect)
    inertia_error: InertiaErrorEffect = field(default_factory=InertiaErrorEffect)
    hose_forces: HoseForcesEffect = field(default_factory=HoseForcesEffect)
    oil_mass: OilMassEffect = field(default_factory=OilMassEffect)
    elastic_deflection: ElasticDeflectionEffect = field(default_factory=ElasticDeflectionEffect)
    swinging_payload: SwingingPayloadEffect = field(default_factory=SwingingPayloadEffect)

    # ---------------------------------------------------------------- switching
    @classmethod
    def group_names(cls) -> list[str]:
        """The field groups (= effect names)."""
        return [f.name for f in fields(cls)]

    def _group(self, name: str):
        if name not in self.group_names():
            get_effect(name)  # raises with the list of known names if unknown everywhere
            raise KeyError(f"PlantEffects has no group {name!r}")
        return getattr(self, name)

    def is_on(self, name: str) -> bool:
        """Is the effect switched on (and, for variants, its base effect too)?"""
        if not self._group(name).enabled:
            return False
        eff = EFFECTS.get(name)
        return all(self.is_on(r) for r in (eff.requires if eff else ()))

    def enabled_effects(self) -> list[str]:
        """Names of the groups switched on (declaration order)."""
        return [n for n in self.group_names() if getattr(self, n).enabled]

    def enable(self, *names: str, **group_overrides) -> PlantEffects:
        """A copy with ``names`` on at their current magnitudes.

        ``group_overrides`` maps a group name to a dict of field values (also switches it on),
        e.g. ``enable(seal_friction={"scale": 1.2})``.
        """
        new = {n: replace(self._group(n), enabled=True) for n in names}
        for n, vals in group_overrides.items():
            new[n] = replace(new.get(n, self._group(n)), enabled=True, **dict(vals))
        return replace(self, **new)

    def disable(self, *names: str) -> PlantEffects:
        """A copy with ``names`` off."""
        return replace(self, **{n: replace(self._group(n), enabled=False) for n in names})

    @classmethod
    def realistic(cls) -> PlantEffects:
        """Every effect on at the registry's default magnitude, except ``swinging_payload``."""
        return cls().enable(*[n for n in cls.group_names() if n != "swinging_payload"])

    def draw(self, rng: np.random.Generator, names=None) -> PlantEffects:
        """A copy with ``names`` (default: the effects on) on and magnitudes drawn from the
        registry ranges (uniform or log-uniform), in registry order for reproducibility."""
        names = self.enabled_effects() if names is None else list(names)
        out = self
        for n in names:
            eff = get_effect(n)
            vals = {p.field: _draw_value(rng, p) for p in eff.parameters}
            out = replace(out, **{n: replace(out._group(n), enabled=True, **vals)})
        return out

    def to_dict(self) -> dict:
        """Plain nested dict (for the ground-truth metadata)."""
        return {n: asdict(getattr(self, n)) for n in self.group_names()}

    # ------------------------------------------------------- component builders
    def seal_friction_params(self, base: SealFrictionParams | None = None) -> SealFrictionParams | None:
        """Seal friction of the plant, or None if ``seal_friction`` is off.

        Stribeck off → F_S = F_C; asymmetry off → a = 0; settling off → no dwell growth.
        """
        if not self.is_on("seal_friction"):
            return None
        b = base or SealFrictionParams()
        sf, st, ar, ss = self.seal_friction, self.stribeck, self.asymmetric_rod_seal, self.standstill_settling
        return replace(
            b,
            scale=sf.scale,
            viscous=sf.viscous,
            bristle_stiffness=sf.bristle_stiffness,
            stiction_ratio=st.stiction_ratio if self.is_on("stribeck") else 1.0,
            stribeck_velocity=st.stribeck_velocity if self.is_on("stribeck") else b.stribeck_velocity,
            rod_asymmetry=ar.rod_asymmetry if self.is_on("asymmetric_rod_seal") else 0.0,
            settle_gain=ss.settle_gain if ss.enabled else 0.0,
            settle_time=ss.settle_time,
        )

    def bearing_friction_params(self, base: BearingFrictionParams | None = None) -> BearingFrictionParams | None:
        """Bearing friction, or None if off."""
        if not self.bearing_friction.enabled:
            return None
        return replace(base or BearingFrictionParams(), mu=self.bearing_friction.mu)

    def valve_params(self, base: ValveParams | None = None) -> ValveParams:
        """Valve with the settling leakage (off: the base leakage)."""
        b = base or ValveParams()
        ss = self.standstill_settling
        return replace(b, leakage_conductance=ss.valve_leakage) if ss.enabled else b

    def line_params(self, base: LineParams | None = None) -> LineParams:
        """Lines with the sensor line section (off: the sensor at the port, no drop)."""
        b = base or LineParams()
        lp = self.line_pressure_drop
        if not lp.enabled:
            return replace(b, sensor_line_length=0.0)
        return replace(b, sensor_line_length=lp.sensor_line_length, sensor_line_diameter=lp.sensor_line_diameter)

    def oil_temperature_k(self) -> float:
        """Oil temperature [K] (off: the hydraulics' reference temperature)."""
        return self.oil_temperature.temperature if self.oil_temperature.enabled else _REFERENCE_TEMPERATURE

    def imu_params(self, rng: np.random.Generator, base: ImuParams | None = None) -> ImuParams:
        """One IMU's realised errors, drawn with ``rng`` (call once per IMU, in a fixed order).

        Biases and misalignments are normal with the groups' standard deviations, scale errors
        uniform in ±scale (:meth:`ImuParams.draw`); the delay is the bus delay
        :meth:`imu_delay`, the same for all units. Effects that are off leave the base values.
        """
        b = base or ImuParams()
        bi, sc, mi, no = self.imu_bias, self.imu_scale, self.imu_misalignment, self.imu_noise
        keep = ("sample_rate", "accel_range", "gyro_range", "accel_resolution", "gyro_resolution",
                "bandwidth", "derivative_samples", "drop_rate")
        p = ImuParams.draw(
            rng,
            accel_noise=no.accel_noise if no.enabled else b.accel_noise,
            gyro_noise=no.gyro_noise if no.enabled else b.gyro_noise,
            accel_bias=bi.accel_bias if bi.enabled else 0.0,
            gyro_bias=bi.gyro_bias if bi.enabled else 0.0,
            scale=sc.scale if sc.enabled else 0.0,
            misalignment_y=mi.mount_angle_error if mi.enabled else 0.0,
            misalignment_xz=mi.tilt_error if mi.enabled else 0.0,
            delay=0.0,
            **{k: getattr(b, k) for k in keep},
        )
        if not bi.enabled:
            p = replace(p, accel_bias=b.accel_bias, gyro_bias=b.gyro_bias)
        if not sc.enabled:
            p = replace(p, accel_scale=b.accel_scale, gyro_scale=b.gyro_scale)
        if not mi.enabled:
            p = replace(p, misalignment=b.misalignment)
        return replace(p, delay=self.imu_delay() if self.sensor_time_lag.enabled else b.delay)

    def imu_delay(self) -> float:
        """The IMUs' CAN delay against the pressures [s] (0 when ``sensor_time_lag`` is off)."""
        return self.sensor_time_lag.imu_delay if self.sensor_time_lag.enabled else 0.0

    def pressure_sensor_params(self, rng: np.random.Generator,
                               base: PressureSensorParams | None = None) -> PressureSensorParams:
        """One pressure sensor's realised errors (off: the base sensor, ideal by default)."""
        b = base or PressureSensorParams()
        pe = self.pressure_sensor_errors
        if not pe.enabled:
            return b
        return replace(b, noise=pe.noise, offset=float(rng.normal(0.0, pe.offset)),
                       gain_error=float(rng.normal(0.0, pe.gain_error)),
                       resolution=b.resolution or (b.range_max - b.range_min) / 4096)

    def as_built_kwargs(self) -> dict:
        """Keyword arguments for the mechanics' ``AsBuilt`` (tolerances and the extra mass)."""
        ie, eb = self.inertia_error, self.extra_boom_mass
        return {
            "mass_tolerance": ie.mass_tolerance if ie.enabled else 0.0,
            "cog_tolerance": ie.cog_tolerance if ie.enabled else 0.0,
            "valve_mass": eb.mass if eb.enabled else 0.0,
            "valve_position": (eb.x, 0.0, eb.z) if eb.enabled else None,
        }

    def plant_settings(self) -> dict:
        """Flat settings in the key names ``dynweisys.sim.plant`` reads (SI).

        Keys: ``seal_friction`` (SealFrictionParams or None), ``bearing_friction``
        (BearingFrictionParams or None), ``sensor_line_length`` [m], ``sensor_line_diameter`` [m],
        ``imu_lag`` [s], ``imu_bias`` [m/s²], ``imu_gyro_bias`` [rad/s], ``imu_scale`` [-],
        ``imu_misalignment`` [rad], ``imu_tilt`` [rad], ``imu_noise`` [m/s²], ``imu_gyro_noise``
        [rad/s], ``pressure_noise`` [Pa], ``pressure_offset`` [Pa], ``pressure_gain_error`` [-],
        ``valve_leakage`` [m³/(s Pa)], ``oil_temperature`` [K], ``as_built`` (dict),
        ``hose_stiffness`` ((J1, J2) [N m/rad] or None), ``oil_mass_density`` ([kg/m³] or None),
        ``elastic_deflection`` (dict or None), ``swinging_payload`` (dict or None).
        """
        on = self.is_on
        return {
            "seal_friction": self.seal_friction_params(),
            "bearing_friction": self.bearing_friction_params(),
            "sensor_line_length": self.line_params().sensor_line_length,
            "sensor_line_diameter": self.line_params().sensor_line_diameter,
            "imu_lag": self.imu_delay(),
            "imu_bias": self.imu_bias.accel_bias if on("imu_bias") else 0.0,
            "imu_gyro_bias": self.imu_bias.gyro_bias if on("imu_bias") else 0.0,
            "imu_scale": self.imu_scale.scale if on("imu_scale") else 0.0,
            "imu_misalignment": self.imu_misalignment.mount_angle_error if on("imu_misalignment") else 0.0,
            "imu_tilt": self.imu_misalignment.tilt_error if on("imu_misalignment") else 0.0,
            "imu_noise": self.imu_noise.accel_noise if on("imu_noise") else 0.0,
            "imu_gyro_noise": self.imu_noise.gyro_noise if on("imu_noise") else 0.0,
            "pressure_noise": self.pressure_sensor_errors.noise if on("pressure_sensor_errors") else 0.0,
            "pressure_offset": self.pressure_sensor_errors.offset if on("pressure_sensor_errors") else 0.0,
            "pressure_gain_error": self.pressure_sensor_errors.gain_error if on("pressure_sensor_errors") else 0.0,
            "valve_leakage": self.valve_params().leakage_conductance,
            "oil_temperature": self.oil_temperature_k(),
            "as_built": self.as_built_kwargs(),
            "hose_stiffness": ((self.hose_forces.j1_stiffness, self.hose_forces.j2_stiffness)
                               if on("hose_forces") else None),
            "oil_mass_density": self.oil_mass.density if on("oil_mass") else None,
            "elastic_deflection": ({k: v for k, v in asdict(self.elastic_deflection).items() if k != "enabled"}
                                   if on("elastic_deflection") else None),
            "swinging_payload": ({k: v for k, v in asdict(self.swinging_payload).items() if k != "enabled"}
                                 if on("swinging_payload") else None),
        }

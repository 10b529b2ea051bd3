"""Plant hydraulics: chamber pressures of one hydraulic function (valve, lines, cylinders).

"The real loader"'s oil side (DESIGN §6). One :class:`HydraulicFunction` models one function
(boom or bucket): a proportional closed-centre 4/3 valve fed by a flow-limited pump with a
relief valve, a return line whose back pressure grows with flow (thesis fig. 4.7), two (or n)
parallel cylinders that share the valve and the lines, laminar line pressure drop between the
pressure sensor and the cylinder port (eq. A.19, A.22), valve and piston leakage (standstill
settling, A.6) and a temperature-dependent viscosity.

API summary
-----------
``OilParams``, ``SupplyParams``, ``ValveParams``, ``LineParams``
    Frozen parameter dataclasses (SI; temperatures in K; pressures gauge, Pa).
``HydraulicFunctionParams.from_cylinders(cylinders, **groups)``
    Parameters of one function from the machine description's :class:`CylinderSpec` list.
``HydraulicState``
    Mutable state: chamber pressures ``p_a``, ``p_b`` [Pa] (one node per side, shared by the
    cylinders of the function), their last rates, valve spool position, oil temperature [K].
``HydraulicFunction(params)``
    ``initial_state(stroke, p_a=None, p_b=None, temperature=None)``;
    ``step(state, dt, command, stroke, velocity, pump_flow=None, return_flow_other=0.0)``
    advances the state in place (semi-implicit, stable at dt = 1e-3 s; the keywords couple
    functions that share one pump and return line via ``state.pump_demand``/``return_flow``); ``derivative(state, command, stroke, velocity)`` gives (ṗ_A, ṗ_B);
    ``cylinder_forces(state, friction=0)`` → ``p_A A_A − p_B A_B − F_friction`` per cylinder [N];
    ``sensor_pressures(state, stroke, velocity)`` → (p_A,sensor, p_B,sensor) [Pa] (eq. A.22);
    ``chamber_volumes(stroke)``, ``oil_mass(stroke)`` per cylinder; ``stiffness(stroke)`` [N/m].
``hydraulic_stiffness(area_a, area_b, volume_a, volume_b, bulk_modulus)``
    Analytic hydraulic spring k_h = β (A_A²/V_A + A_B²/V_B) [N/m].
``orifice_flow``, ``return_line_pressure``, ``laminar_line_conductance``, ``walther_viscosity``
    Pure functions behind the model.

Model
-----
Stroke ``s`` is the cylinder's pin-to-pin length [m] (the URDF prismatic joint value, between
``stroke_min`` and ``stroke_max``); ``ṡ > 0`` extends. Chamber volumes
``V_A,i = V_A0,i + A_A,i (s_i − s_min,i)``, ``V_B,i = V_B0,i + A_B,i (s_max,i − s_i)``. The
cylinders of one function are hydraulically connected with negligible resistance, so each side
is one pressure node::

    ṗ_A = β / (Σ V_A,i + V_hose,A) · (Q_A,valve − Σ A_A,i ṡ_i − Q_leak,A − Σ Q_int,i)
    ṗ_B = β / (Σ V_B,i + V_hose,B) · (Q_B,valve + Σ A_B,i ṡ_i − Q_leak,B + Σ Q_int,i)

with ``Q_int,i = k_int (p_A − p_B)`` (piston leakage), ``Q_leak = k_vl (p − p_tank)`` (spool
clearance to tank; both laminar, ∝ 1/η(T)) plus the work-port shock valves' flow above their
cracking pressure. Valve: spool position ``x_v`` follows the command
``u ∈ [−1, 1]`` with a first-order lag; the opening area rises linearly beyond a dead band;
``x_v > 0`` connects P→A and B→T (extend), ``x_v < 0`` P→B and A→T, ``x_v = 0`` blocks both
ports. Orifice: ``Δp = Q|Q|/c² + r_lam Q`` with ``c = C_d A_v sqrt(2/ρ)`` (turbulent orifice, with a
laminar term that makes it smooth through Δp = 0). Supply: pressure source at the relief
setting ``p_max`` with the pump flow as upper limit and a load-check (no backflow to P). Return:
``p_return = p_tank + R_ret Q + k_ret Q²`` in series with the metering orifice (fig. 4.7).
Sensors sit ``l`` before the port of cylinder ``sensor_cylinder``; the line section is a laminar
throttle ``Δp = Q/k_D``, ``k_D = π r⁴ / (8 η l)`` (eq. A.19) with ``Q`` the flow into that
chamber, so ``p_sensor = p_chamber + Q_in/k_D`` (eq. A.22, eq. 1.4).

Integration: linearly implicit (Rosenbrock–) Euler on the two pressure nodes,
``p⁺ = p + (I − h J)⁻¹ h f(p)`` with the analytic 2×2 Jacobian ``J = ∂f/∂p`` (the orifice
relation gives ∂Q/∂Δp = 1/(2a|Q| + b)) and the piston velocity held over the step. It is L-stable for the pressure-only dynamics (orifice
and leakage time constants far below 1 ms are damped, not amplified) and, when the mechanics
supplies the velocity of the current step (symplectic coupling), stable for the hydraulic
spring–mass oscillation as long as ω_h dt < 2. ``max_substep`` sub-steps long calls.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "DEFAULT_BULK_MODULUS",
    "DEFAULT_OIL_DENSITY",
    "ISO_VG46_NU_40C",
    "ISO_VG46_NU_100C",
    "OilParams",
    "SupplyParams",
    "ValveParams",
    "LineParams",
    "HydraulicFunctionParams",
    "HydraulicState",
    "HydraulicFunction",
    "hydraulic_stiffness",
    "orifice_flow",
    "return_line_pressure",
    "laminar_line_conductance",
    "walther_viscosity",
]

#: Effective bulk modulus of mineral oil in steel pipes and hoses with a little entrained air
#: [Pa]; 1.2–1.6 GPa are usual for mobile hydraulics (Merritt, Hydraulic Control Systems, 1967).
DEFAULT_BULK_MODULUS = 1.4e9
#: Density of mineral hydraulic oil at ~50 °C [kg/m³] (ISO VG 46 data sheets: 860–880).
DEFAULT_OIL_DENSITY = 870.0
#: Kinematic viscosity of an ISO VG 46 oil at 40 °C [m²/s] (ISO 3448 mid-point).
ISO_VG46_NU_40C = 46.0e-6
#: Kinematic viscosity of an ISO VG 46 oil with viscosity index ≈ 100 at 100 °C [m²/s]
#: (ISO 2909 table for VI = 100).
ISO_VG46_NU_100C = 6.8e-6
_T0 = 273.15


def walther_viscosity(temperature, nu_40: float = ISO_VG46_NU_40C, nu_100: float = ISO_VG46_NU_100C):
    """Kinematic viscosity from the Walther equation (ASTM D341) through two data points.

    Parameters
    ----------
    temperature : float or ndarray
        Oil temperature [K].
    nu_40, nu_100 : float
        Kinematic viscosity at 40 °C and 100 °C [m²/s].

    Returns
    -------
    float or ndarray
        Kinematic viscosity ν [m²/s].

    Notes
    -----
    ``log10 log10(ν_cSt + 0.7) = A − B log10(T)``; A, B from the two points. Thesis 1.2.4: the
    pressure drop and the leakage depend on the oil temperature through the viscosity.
    """
    w40 = math.log10(math.log10(nu_40 * 1e6 + 0.7))
    w100 = math.log10(math.log10(nu_100 * 1e6 + 0.7))
    t40, t100 = math.log10(_T0 + 40.0), math.log10(_T0 + 100.0)
    b = (w40 - w100) / (t100 - t40)
    a = w40 + b * t40
    w = a - b * np.log10(np.asarray(temperature, dtype=float))
    nu_cst = 10.0 ** (10.0**w) - 0.7
    out = nu_cst * 1e-6
    return float(out) if np.ndim(out) == 0 else out


def laminar_line_conductance(diameter: float, length: float, dynamic_viscosity: float) -> float:
    """Laminar throttle conductance k_D = π r⁴ / (8 η l) of a line (eq. A.19, Hagen–Poiseuille).

    Parameters
    ----------
    diameter : float
        Inner diameter 2r [m].
    length : float
        Line length l [m]; ``0`` gives ``inf`` (no pressure drop).
    dynamic_viscosity : float
        η [Pa s].

    Returns
    -------
    float
        k_D [m³/(s Pa)] with ``Q = k_D Δp``.
    """
    if length <= 0.0:
        return math.inf
    r = 0.5 * diameter
    return math.pi * r**4 / (8.0 * dynamic_viscosity * length)


def _path_flow(dp: float, c: float, r_lin: float, k_quad: float) -> float:
    """Flow through ``Δp = (1/c² + k_quad) Q|Q| + r_lin Q`` solved for Q (stable root form)."""
    if c <= 0.0:
        return 0.0
    c2 = c * c
    bc2 = r_lin * c2
    disc = bc2 * bc2 + 4.0 * (1.0 + k_quad * c2) * c2 * abs(dp)
    den = bc2 + math.sqrt(disc)
    if den <= 0.0:
        return 0.0
    return 2.0 * c2 * dp / den


def orifice_flow(dp: float, area: float, discharge_coefficient: float = 0.7,
                 density: float = DEFAULT_OIL_DENSITY, transition_pressure: float = 2.0e4) -> float:
    """Smooth turbulent orifice flow Q = C_d A sqrt(2|Δp|/ρ) sign(Δp) (regularised at Δp → 0).

    Parameters
    ----------
    dp : float
        Pressure difference across the orifice [Pa].
    area : float
        Opening area A_v [m²].
    discharge_coefficient : float
        C_d [-].
    density : float
        ρ [kg/m³].
    transition_pressure : float
        p_tr [Pa]: below about this Δp the relation turns linear (laminar); above it the flow
        is lower than the turbulent law by about ``½ sqrt(p_tr/|Δp|)`` (relative).

    Returns
    -------
    float
        Volume flow Q [m³/s], same sign as ``dp``.

    Notes
    -----
    Solves ``Δp = Q|Q|/c² + (sqrt(p_tr)/c) Q`` with ``c = C_d A sqrt(2/ρ)``.
    """
    c = discharge_coefficient * area * math.sqrt(2.0 / density)
    if c <= 0.0:
        return 0.0
    return _path_flow(dp, c, math.sqrt(transition_pressure) / c, 0.0)


def return_line_pressure(flow, tank_pressure: float = 0.0, resistance: float = 2.0e8,
                         quadratic: float = 3.0e11):
    """Back pressure of the return line, p_return = p_tank + R_ret Q + k Q² (fig. 4.7).

    Parameters
    ----------
    flow : float or ndarray
        Return flow Q ≥ 0 [m³/s] (negative values are treated with ``Q|Q|``).
    tank_pressure : float
        p_tank [Pa] (gauge).
    resistance : float
        Linear coefficient R_ret [Pa s/m³] (filter, cooler: laminar part).
    quadratic : float
        Quadratic coefficient k [Pa s²/m⁶] (fittings, valve body: turbulent part).

    Returns
    -------
    float or ndarray
        p_return [Pa].
    """
    q = np.asarray(flow, dtype=float)
    out = tank_pressure + resistance * q + quadratic * q * np.abs(q)
    return float(out) if out.ndim == 0 else out


def hydraulic_stiffness(area_a, area_b, volume_a, volume_b, bulk_modulus: float = DEFAULT_BULK_MODULUS):
    """Hydraulic spring stiffness of a locked cylinder, k_h = β (A_A²/V_A + A_B²/V_B).

    Parameters
    ----------
    area_a, area_b : float or ndarray
        Effective piston-side and rod-side areas [m²] (for n synchronised cylinders on one
        node: the sums Σ A).
    volume_a, volume_b : float or ndarray
        Oil volumes of the piston-side and rod-side nodes, including hoses [m³].
    bulk_modulus : float
        Effective β [Pa].

    Returns
    -------
    float or ndarray
        k_h [N/m]: force change per displacement with the valve closed. A mass m on it
        oscillates at ω = sqrt(k_h / m).
    """
    return bulk_modulus * (np.asarray(area_a) ** 2 / volume_a + np.asarray(area_b) ** 2 / volume_b)


@dataclass(frozen=True)
class OilParams:
    """Hydraulic oil.

    Parameters
    ----------
    bulk_modulus : float
        Effective bulk modulus β [Pa] (oil, hose compliance, air).
    density : float
        ρ [kg/m³].
    nu_40, nu_100 : float
        Kinematic viscosity at 40 °C / 100 °C [m²/s] (Walther fit, :func:`walther_viscosity`).
    reference_temperature : float
        Temperature at which the laminar leakage conductances are specified [K].
    """

    bulk_modulus: float = DEFAULT_BULK_MODULUS
    density: float = DEFAULT_OIL_DENSITY
    nu_40: float = ISO_VG46_NU_40C
    nu_100: float = ISO_VG46_NU_100C
    reference_temperature: float = _T0 + 50.0

    def dynamic_viscosity(self, temperature: float) -> float:
        """η(T) = ρ ν(T) [Pa s] at temperature [K]."""
        return self.density * walther_viscosity(temperature, self.nu_40, self.nu_100)


@dataclass(frozen=True)
class SupplyParams:
    """Pump, relief valve and return line (shared by the functions of one valve block).

    Parameters
    ----------
    pump_flow : float
        Pump flow available to this function [m³/s] (fixed displacement × engine speed; 80 l/min
        is a mid-size tractor's open-centre pump, a scenario parameter).
    relief_pressure : float
        Main relief setting p_max [Pa] (thesis 2.9.1: up to 200 bar on agricultural tractors).
    tank_pressure : float
        p_tank [Pa] gauge.
    return_resistance : float
        R_ret [Pa s/m³]; with ``return_quadratic`` ≈ 5 bar at 60 l/min (typical return filter +
        cooler + coupler; the thesis' fig. 4.7 shows the rise but its values are not in the text).
    return_quadratic : float
        k [Pa s²/m⁶].
    """

    pump_flow: float = 80.0 / 60000.0
    relief_pressure: float = 200.0e5
    tank_pressure: float = 0.0
    return_resistance: float = 2.0e8
    return_quadratic: float = 3.0e11


@dataclass(frozen=True)
class ValveParams:
    """Proportional closed-centre 4/3 directional valve of one function.

    Parameters
    ----------
    max_area : float
        Opening area of each metering edge at full spool stroke [m²] (4e-5 m² passes 80 l/min
        at 10 bar).
    discharge_coefficient : float
        C_d [-].
    deadband : float
        Spool overlap as a fraction of the stroke [-]: no opening below it.
    time_constant : float
        First-order spool lag [s] (pilot-operated mobile valves: 30–80 ms).
    transition_pressure : float
        Laminar/turbulent transition of the orifice law [Pa] (see :func:`orifice_flow`).
    leakage_conductance : float
        Spool-clearance leakage of each work port to tank at the reference temperature
        [m³/(s Pa)]; 0 = tight. ≈2e-15 is ≈1.2 cm³/min at 100 bar (A.6 standstill settling).
    piston_leakage_conductance : float
        Internal leakage across each piston seal A↔B at the reference temperature [m³/(s Pa)].
    port_relief_pressure : float
        Cracking pressure of the work-port shock valves [Pa] (above the main relief; ``inf``:
        none). They protect the chambers when the mechanics drives the cylinder.
    port_relief_conductance : float
        Slope of the shock valves' flow above cracking [m³/(s Pa)] (1.3e-9: 80 l/min at 10 bar
        override).
    """

    max_area: float = 4.0e-5
    discharge_coefficient: float = 0.7
    deadband: float = 0.05
    time_constant: float = 0.05
    transition_pressure: float = 2.0e4
    leakage_conductance: float = 0.0
    piston_leakage_conductance: float = 0.0
    port_relief_pressure: float = 250.0e5
    port_relief_conductance: float = 1.3e-9


@dataclass(frozen=True)
class LineParams:
    """Hoses and the sensor line section of one function.

    Parameters
    ----------
    hose_volume_a, hose_volume_b : float
        Oil volume of the lines valve → cylinders, piston and rod side [m³] (≈3 m of 1/2" hose).
    sensor_line_length : float
        Line length between the pressure sensor tap and the cylinder port l [m]; 0 puts the
        sensor at the port (no pressure drop, the thesis' intention in 2.5).
    sensor_line_diameter : float
        Inner diameter 2r of that section [m].
    sensor_cylinder : int
        Index (within the function) of the cylinder the sensors are mounted at.
    """

    hose_volume_a: float = 4.0e-4
    hose_volume_b: float = 4.0e-4
    sensor_line_length: float = 0.0
    sensor_line_diameter: float = 0.010
    sensor_cylinder: int = 0


def _arr(x, n: int, what: str) -> np.ndarray:
    a = np.broadcast_to(np.asarray(x, dtype=float), (n,)).copy()
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be finite, got {x!r}")
    return a


@dataclass(frozen=True)
class HydraulicFunctionParams:
    """Everything that defines one hydraulic function (immutable description).

    Parameters
    ----------
    area_a, area_b : ndarray (n_cyl,)
        Piston-side and rod-side areas A_A, A_B [m²] per cylinder (eq. 4.3).
    stroke_min, stroke_max : ndarray (n_cyl,)
        Pin-to-pin length at the end stops [m].
    dead_volume_a, dead_volume_b : ndarray (n_cyl,)
        Chamber volume at the end of stroke on that side, V_A0, V_B0 [m³].
    oil, supply, valve, line : parameter groups
        See :class:`OilParams`, :class:`SupplyParams`, :class:`ValveParams`, :class:`LineParams`.
    max_substep : float
        Longest internal integration step [s].
    min_pressure : float
        Lower clamp of the chamber pressures (cavitation) [Pa] gauge.
    name : str
        Function name (``"boom"``/``"bucket"``).
    """

    area_a: np.ndarray
    area_b: np.ndarray
    stroke_min: np.ndarray
    stroke_max: np.ndarray
    dead_volume_a: np.ndarray
    dead_volume_b: np.ndarray
    oil: OilParams = field(default_factory=OilParams)
    supply: SupplyParams = field(default_factory=SupplyParams)
    valve: ValveParams = field(default_factory=ValveParams)
    line: LineParams = field(default_factory=LineParams)
    max_substep: float = 1.0e-3
    min_pressure: float = -0.9e5
    name: str = ""

    def __post_init__(self):
        n = np.size(self.area_a)
        for key in ("area_a", "area_b", "stroke_min", "stroke_max", "dead_volume_a", "dead_volume_b"):
            object.__setattr__(self, key, _arr(getattr(self, key), n, key))
        if np.any(self.area_a <= 0) or np.any(self.area_b <= 0):
            raise ValueError("cylinder areas must be positive")
        if np.any(self.stroke_max <= self.stroke_min):
            raise ValueError("stroke_max must exceed stroke_min")
        if np.any(self.dead_volume_a <= 0) or np.any(self.dead_volume_b <= 0):
            raise ValueError("dead volumes must be positive (the ODE divides by the volume)")
        if not 0 <= self.line.sensor_cylinder < n:
            raise ValueError(f"sensor_cylinder {self.line.sensor_cylinder} not in 0..{n - 1}")

    @property
    def n_cylinders(self) -> int:
        """Number of cylinders of the function."""
        return int(self.area_a.size)

    @classmethod
    def from_cylinders(cls, cylinders: Sequence, dead_length: float = 0.03, **groups) -> HydraulicFunctionParams:
        """Parameters from the machine description's cylinders of one function.

        Parameters
        ----------
        cylinders : sequence of :class:`dynweisys.machine.CylinderSpec`
            The cylinders sharing one valve (``MachineSpec.cylinders_of(function)``).
        dead_length : float
            Dead volume at each end expressed as an equivalent stroke [m] (ports, cushions).
        **groups
            Overrides of the other fields (``oil=…``, ``supply=…``, ``valve=…``, ``line=…``).
        """
        if not cylinders:
            raise ValueError("a hydraulic function needs at least one cylinder")
        aa = np.array([c.area_a for c in cylinders])
        ab = np.array([c.area_b for c in cylinders])
        groups.setdefault("name", cylinders[0].function)
        return cls(
            area_a=aa,
            area_b=ab,
            stroke_min=np.array([c.stroke_min for c in cylinders]),
            stroke_max=np.array([c.stroke_max for c in cylinders]),
            dead_volume_a=aa * dead_length,
            dead_volume_b=ab * dead_length,
            **groups,
        )


@dataclass
class HydraulicState:
    """Mutable state of one hydraulic function.

    Attributes
    ----------
    p_a, p_b : float
        Chamber pressures of the piston-side and rod-side nodes [Pa] gauge.
    dp_a, dp_b : float
        Their rates over the last step [Pa/s] (for the compressibility flow at the sensor).
    spool : float
        Valve spool position x_v ∈ [−1, 1] [-].
    q_a, q_b : float
        Valve flows into the A and B lines at the end of the last step [m³/s].
    temperature : float
        Oil temperature [K].
    time : float
        Simulated time [s].
    """

    p_a: float
    p_b: float
    dp_a: float = 0.0
    dp_b: float = 0.0
    spool: float = 0.0
    temperature: float = _T0 + 50.0
    time: float = 0.0
    q_a: float = 0.0
    q_b: float = 0.0

    @property
    def pump_demand(self) -> float:
        """Flow this function draws from the pump [m³/s]."""
        return max(self.q_a, 0.0) + max(self.q_b, 0.0)

    @property
    def return_flow(self) -> float:
        """Flow this function sends into the return line [m³/s]."""
        return max(-self.q_a, 0.0) + max(-self.q_b, 0.0)


class HydraulicFunction:
    """One hydraulic function: valve, lines and n parallel cylinders (see module docstring).

    Parameters
    ----------
    params : HydraulicFunctionParams
        The immutable description.

    Examples
    --------
    The boom function of the reference loader: cylinder forces at 50 bar / 5 bar, then one
    step with the valve closed while the cylinders are pushed in at 1 cm/s (pressure rises).

    >>> from dynweisys.machine import read_machine_spec, reference_urdf
    >>> spec = read_machine_spec(reference_urdf())
    >>> hyd = HydraulicFunction(HydraulicFunctionParams.from_cylinders(spec.cylinders_of("boom")))
    >>> st = hyd.initial_state(stroke=[1.2, 1.2], p_a=50e5, p_b=5e5)
    >>> f = hyd.cylinder_forces(st)
    >>> round(float(f[0]))  # 50 bar · A_A − 5 bar · A_B
    23248
    >>> _ = hyd.step(st, 1e-3, 0.0, [1.2, 1.2], [-0.01, -0.01])
    >>> bool(st.p_a > 50e5 and st.p_b < 5e5)
    True
    """

    def __init__(self, params: HydraulicFunctionParams):
        self.params = params

    # --- geometry -------------------------------------------------------------------------
    def chamber_volumes(self, stroke) -> tuple[np.ndarray, np.ndarray]:
        """Chamber volumes V_A,i, V_B,i [m³] per cylinder at pin-to-pin lengths ``stroke`` [m].

        Strokes outside the end stops are clipped (the mechanics owns the stops).
        """
        P = self.params
        s = np.clip(_arr(stroke, P.n_cylinders, "stroke"), P.stroke_min, P.stroke_max)
        va = P.dead_volume_a + P.area_a * (s - P.stroke_min)
        vb = P.dead_volume_b + P.area_b * (P.stroke_max - s)
        return va, vb

    def node_volumes(self, stroke) -> tuple[float, float]:
        """Total oil volume of the piston-side and rod-side nodes incl. hoses [m³]."""
        va, vb = self.chamber_volumes(stroke)
        return float(va.sum()) + self.params.line.hose_volume_a, float(vb.sum()) + self.params.line.hose_volume_b

    def oil_mass(self, stroke) -> np.ndarray:
        """Oil mass inside each cylinder, ρ (V_A,i + V_B,i) [kg] (thesis 4.5.2.2)."""
        va, vb = self.chamber_volumes(stroke)
        return self.params.oil.density * (va + vb)

    def stiffness(self, stroke) -> float:
        """Hydraulic spring of the locked function for a common displacement of all cylinders.

        k_h = β ((Σ A_A)²/V_A + (Σ A_B)²/V_B) [N/m] with the node volumes incl. hoses; the sum
        of the cylinder forces changes by −k_h δs for a displacement δs of every cylinder.
        """
        va, vb = self.node_volumes(stroke)
        P = self.params
        return float(hydraulic_stiffness(P.area_a.sum(), P.area_b.sum(), va, vb, P.oil.bulk_modulus))

    # --- state ----------------------------------------------------------------------------
    def initial_state(self, stroke=None, p_a: float | None = None, p_b: float | None = None,
                      temperature: float | None = None) -> HydraulicState:
        """A state at rest: closed valve, given (default: tank) pressures [Pa], oil temperature [K].

        ``stroke`` is accepted for symmetry with :meth:`step` and not needed (the volumes are
        evaluated at every step). For a state in equilibrium with a load, solve
        ``p_A ΣA_A − p_B ΣA_B = F_load`` for p_A at the wanted p_B.
        """
        pt = self.params.supply.tank_pressure
        return HydraulicState(
            p_a=pt if p_a is None else float(p_a),
            p_b=pt if p_b is None else float(p_b),
            temperature=self.params.oil.reference_temperature if temperature is None else float(temperature),
        )

    def opening_area(self, spool: float) -> float:
        """Metering-edge area A_v(x_v) [m²]: 0 inside the dead band, then linear to ``max_area``."""
        v = self.params.valve
        frac = (abs(spool) - v.deadband) / (1.0 - v.deadband)
        return v.max_area * min(max(frac, 0.0), 1.0)

    def _viscosity_ratio(self, temperature: float) -> float:
        oil = self.params.oil
        if temperature == oil.reference_temperature:
            return 1.0
        return oil.dynamic_viscosity(oil.reference_temperature) / oil.dynamic_viscosity(temperature)

    def sensor_line_conductance(self, temperature: float) -> float:
        """k_D of the sensor→cylinder section at the oil temperature [m³/(s Pa)] (eq. A.19)."""
        ln = self.params.line
        return laminar_line_conductance(ln.sensor_line_diameter, ln.sensor_line_length,
                                        self.params.oil.dynamic_viscosity(temperature))

    # --- flows ----------------------------------------------------------------------------
    def _valve(self, spool: float, p_a: float, p_b: float, pump_flow: float | None = None,
               return_flow_other: float = 0.0) -> tuple[float, float, float, float]:
        """Valve flows into the A and B lines and their slopes ∂Q_A/∂p_A, ∂Q_B/∂p_B.

        ``return_flow_other`` [m³/s] is the flow of other functions in the shared return line:
        with Q_o ≥ 0 the meter-out path ``Δp = Q²/c² + r Q + R (Q + Q_o) + k (Q + Q_o)²`` is the
        usual form with Δp reduced by p_return(Q_o) − p_tank and the linear term raised by 2 k Q_o.
        """
        P = self.params
        area = self.opening_area(spool)
        if area <= 0.0:
            return 0.0, 0.0, 0.0, 0.0
        v, s, oil = P.valve, P.supply, P.oil
        c = v.discharge_coefficient * area * math.sqrt(2.0 / oil.density)
        r_lam = math.sqrt(v.transition_pressure) / c
        a_sup = 1.0 / (c * c)
        q_max = s.pump_flow if pump_flow is None else max(float(pump_flow), 0.0)
        q_o = max(float(return_flow_other), 0.0)
        a_ret = a_sup + s.return_quadratic
        b_ret = r_lam + s.return_resistance + 2.0 * s.return_quadratic * q_o
        p_back = s.tank_pressure + s.return_resistance * q_o + s.return_quadratic * q_o * q_o

        def supply(p):  # P -> line through the meter-in edge, load check, pump limit
            q = _path_flow(s.relief_pressure - p, c, r_lam, 0.0)
            if q <= 0.0:
                return 0.0, 0.0
            if q >= q_max:
                return q_max, 0.0
            return q, -1.0 / (2.0 * a_sup * q + r_lam)

        def drain(p):  # line -> tank through the meter-out edge and the return line
            q = _path_flow(p - p_back, c, b_ret, s.return_quadratic)
            return -q, -1.0 / (2.0 * a_ret * abs(q) + b_ret)

        if spool > 0.0:
            (qa, da), (qb, db) = supply(p_a), drain(p_b)
        else:
            (qa, da), (qb, db) = drain(p_a), supply(p_b)
        return qa, qb, da, db

    def valve_flows(self, spool: float, p_a: float, p_b: float, pump_flow: float | None = None,
                    return_flow_other: float = 0.0) -> tuple[float, float]:
        """Valve flows into the A and B lines [m³/s] (negative = out of the line to tank)."""
        qa, qb, _, _ = self._valve(spool, p_a, p_b, pump_flow, return_flow_other)
        return qa, qb

    def _rhs_jac(self, spool, p_a, p_b, flow_a, flow_b, cap_a, cap_b, visc_ratio,
                 pump_flow=None, return_flow_other=0.0):
        """(ṗ_A, ṗ_B) and the analytic Jacobian ((j11, j12), (j21, j22)) = ∂ṗ/∂p."""
        P = self.params
        qa, qb, dqa, dqb = self._valve(spool, p_a, p_b, pump_flow, return_flow_other)
        pt = P.supply.tank_pressure
        k_vl = P.valve.leakage_conductance * visc_ratio
        k_int = P.valve.piston_leakage_conductance * visc_ratio * P.n_cylinders
        q_int = k_int * (p_a - p_b)
        p_rel, k_rel = P.valve.port_relief_pressure, P.valve.port_relief_conductance
        ka = k_rel if p_a > p_rel else 0.0
        kb = k_rel if p_b > p_rel else 0.0
        dpa = (qa - flow_a - k_vl * (p_a - pt) - q_int - ka * (p_a - p_rel)) / cap_a
        dpb = (qb + flow_b - k_vl * (p_b - pt) + q_int - kb * (p_b - p_rel)) / cap_b
        j11 = (dqa - k_vl - k_int - ka) / cap_a
        j12 = k_int / cap_a
        j21 = k_int / cap_b
        j22 = (dqb - k_vl - k_int - kb) / cap_b
        return dpa, dpb, j11, j12, j21, j22

    def _rhs(self, spool, p_a, p_b, flow_a, flow_b, cap_a, cap_b, visc_ratio):
        """(ṗ_A, ṗ_B) for given pressures; flow_a = Σ A_A ṡ, flow_b = Σ A_B ṡ [m³/s]."""
        return self._rhs_jac(spool, p_a, p_b, flow_a, flow_b, cap_a, cap_b, visc_ratio)[:2]

    def derivative(self, state: HydraulicState, command: float, stroke, velocity) -> tuple[float, float]:
        """Pressure rates (ṗ_A, ṗ_B) [Pa/s] at the state (spool as in the state).

        ``command`` is accepted for symmetry with :meth:`step`; the spool lag makes the
        pressure rates independent of it at an instant.
        """
        P = self.params
        vel = _arr(velocity, P.n_cylinders, "velocity")
        va, vb = self.node_volumes(stroke)
        beta = P.oil.bulk_modulus
        return self._rhs(state.spool, state.p_a, state.p_b, float(P.area_a @ vel), float(P.area_b @ vel),
                         va / beta, vb / beta, self._viscosity_ratio(state.temperature))

    def step(self, state: HydraulicState, dt: float, command: float, stroke, velocity, *,
             pump_flow: float | None = None, return_flow_other: float = 0.0) -> HydraulicState:
        """Advance the function by ``dt`` [s] in place and return the state.

        Parameters
        ----------
        state : HydraulicState
            Updated in place.
        dt : float
            Step [s]; sub-stepped to ``params.max_substep``.
        command : float
            Operator command u ∈ [−1, 1] (clipped); u > 0 extends the cylinders.
        stroke : array_like (n_cyl,)
            Pin-to-pin lengths [m], held over the step.
        velocity : array_like (n_cyl,)
            Cylinder speeds ṡ [m/s], held over the step (pass the mechanics' newest velocity).
        pump_flow : float, optional
            Pump flow available to this function in this step [m³/s] (default
            ``params.supply.pump_flow``); lets a plant split one pump between functions using
            the other functions' ``state.pump_demand``.
        return_flow_other : float
            Flow of other functions in the shared return line [m³/s] (their
            ``state.return_flow``); raises this function's back pressure (fig. 4.7).

        Notes
        -----
        Linearly implicit Euler, see the module docstring.
        """
        if not dt > 0.0:
            raise ValueError(f"dt must be positive, got {dt}")
        P = self.params
        u = min(max(float(command), -1.0), 1.0)
        vel = _arr(velocity, P.n_cylinders, "velocity")
        va, vb = self.node_volumes(stroke)
        beta = P.oil.bulk_modulus
        cap_a, cap_b = va / beta, vb / beta
        fa, fb = float(P.area_a @ vel), float(P.area_b @ vel)
        vr = self._viscosity_ratio(state.temperature)
        n_sub = max(1, math.ceil(dt / P.max_substep - 1e-9))
        h = dt / n_sub
        tau = P.valve.time_constant
        pa0, pb0 = state.p_a, state.p_b
        for _ in range(n_sub):
            # spool: exact first-order lag; the flows use its value at the sub-step's middle
            x_mid = u + (state.spool - u) * (math.exp(-0.5 * h / tau) if tau > 0 else 0.0)
            state.spool = u + (state.spool - u) * (math.exp(-h / tau) if tau > 0 else 0.0)
            pa, pb = state.p_a, state.p_b
            f1, f2, j11, j12, j21, j22 = self._rhs_jac(x_mid, pa, pb, fa, fb, cap_a, cap_b, vr,
                                                       pump_flow, return_flow_other)
            m11, m12, m21, m22 = 1.0 - h * j11, -h * j12, -h * j21, 1.0 - h * j22
            det = m11 * m22 - m12 * m21
            r1, r2 = h * f1, h * f2
            state.p_a = max(pa + (m22 * r1 - m12 * r2) / det, P.min_pressure)
            state.p_b = max(pb + (m11 * r2 - m21 * r1) / det, P.min_pressure)
        state.dp_a = (state.p_a - pa0) / dt
        state.dp_b = (state.p_b - pb0) / dt
        state.q_a, state.q_b = self.valve_flows(state.spool, state.p_a, state.p_b, pump_flow,
                                                return_flow_other)
        state.time += dt
        return state

    # --- outputs --------------------------------------------------------------------------
    def cylinder_forces(self, state: HydraulicState, friction=0.0) -> np.ndarray:
        """Force of each cylinder on the mechanics, F = p_A A_A − p_B A_B − F_friction [N] (eq. 4.1).

        Parameters
        ----------
        friction : float or ndarray (n_cyl,)
            Seal friction per cylinder [N], positive when it opposes extension
            (:meth:`dynweisys.sim.friction.SealFriction.step`).

        Returns
        -------
        ndarray (n_cyl,)
            Pushing (extending) force [N].
        """
        P = self.params
        return state.p_a * P.area_a - state.p_b * P.area_b - _arr(friction, P.n_cylinders, "friction")

    def chamber_inflows(self, state: HydraulicState, stroke, velocity) -> tuple[np.ndarray, np.ndarray]:
        """Flow into each cylinder's A and B chamber [m³/s]: displacement + compressibility.

        ``Q_A,i = A_A,i ṡ_i + V_A,i ṗ_A / β``, ``Q_B,i = −A_B,i ṡ_i + V_B,i ṗ_B / β``.
        """
        P = self.params
        vel = _arr(velocity, P.n_cylinders, "velocity")
        va, vb = self.chamber_volumes(stroke)
        beta = P.oil.bulk_modulus
        return P.area_a * vel + va * state.dp_a / beta, -P.area_b * vel + vb * state.dp_b / beta

    def sensor_pressures(self, state: HydraulicState, stroke, velocity) -> tuple[float, float]:
        """True pressures at the sensor taps (before sensor errors) [Pa] (eq. A.22, eq. 1.4).

        ``p_sensor = p_chamber + Q_in / k_D`` for the instrumented cylinder's A and B lines:
        when extending, the piston-side sensor reads high and the rod-side sensor low.
        """
        qa, qb = self.chamber_inflows(state, stroke, velocity)
        k_d = self.sensor_line_conductance(state.temperature)
        i = self.params.line.sensor_cylinder
        if math.isinf(k_d):
            return state.p_a, state.p_b
        return state.p_a + float(qa[i]) / k_d, state.p_b + float(qb[i]) / k_d

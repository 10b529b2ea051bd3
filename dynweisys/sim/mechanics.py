"""Plant mechanics: the loader's closed chain and the tractor on tyres, in MuJoCo.

"The real loader" (DESIGN §6) needs an engine independent of the estimator's Pinocchio model.
:func:`build_mechanics` turns the machine description (URDF + ``<dynweisys>``) into a MuJoCo
model with :class:`mujoco.MjSpec`:

- every URDF link stays a body (``fusestatic="false"``), so the closure frames exist; a site is
  added at each closure frame and IMU frame, and each loop closure becomes a ``connect``
  equality between its two sites (3 rows; the out-of-plane row is redundant and harmless);
- the chassis (URDF root) gets a free joint and stands on four tyres (explicit spring–dampers
  at the wheel points of :class:`~dynweisys.machine.VehicleSpec`, see :class:`Tyres`);
- an "as-built" perturbation (:class:`AsBuilt`): link masses ±3 %, CoGs ±20 mm drawn from a
  seeded generator, an optional extra mass ("valve") on the boom;
- payloads (:class:`Payload`) are bodies welded to the tool carrier (or hanging from a hinge:
  a swinging load); their mass and CoG may change during a run (filling, dumping, shifting a
  load along a pallet fork), which MuJoCo honours because ``body_mass``/``body_ipos`` are read
  at every step;
- accelerometer and gyro sensors at the IMU sites: MuJoCo's accelerometer gives the specific
  force a − g in the sensor axes, as a real IMU does (thesis 2.5, 2.6.6).

Cylinder forces are generalized forces on the prismatic stroke joints (``qfrc_applied``, from
:mod:`dynweisys.sim.hydraulics`); the joint value is the pin-to-pin length, positive force
extends. The stroke joints' URDF limits are the end stops. Contacts are disabled (no collision
geometry); ground contact is the tyre model's.

Conventions: SI; K2 = chassis frame (origin on J1, x forward, z up); world = K1 with z up and
the terrain height ``z = terrain.height(x, y)``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from ..machine import MachineSpec, read_machine_spec

__all__ = [
    "STANDARD_GRAVITY",
    "AsBuilt",
    "Payload",
    "Bump",
    "Terrain",
    "Tyres",
    "Mechanics",
    "build_mechanics",
    "no_payload",
    "known_weight",
    "bucket_load",
    "pallet_fork",
    "bale_clamp",
]

STANDARD_GRAVITY = 9.80665
"""Standard gravity [m/s²] (the plant's gravity; ISO 80000-3)."""


# ============================================================================ descriptions
@dataclass(frozen=True)
class AsBuilt:
    """Deviation of the built machine from its nominal description (manufacturing tolerances).

    Parameters
    ----------
    mass_tolerance : float
        Each moving link's mass is scaled by ``1 + U(−tol, tol)`` [-] (default ±3 %).
    cog_tolerance : float
        Each moving link's CoG is shifted by ``U(−tol, tol)`` per axis [m] (default ±20 mm).
    valve_mass : float
        An extra mass on the boom that the machine description does not know [kg] (a control
        valve block, DESIGN §7 "extra mass on the boom"). 0 = none.
    valve_position : tuple of 3 floats or None
        Its position in the boom frame K3 [m]; None puts it at the boom link's nominal CoG.
    inertia_tolerance : float
        Each moving link's rotational inertia is scaled by a further ``1 + U(−tol, tol)`` [-].
    include_chassis : bool
        Perturb the tractor (URDF root) as well.
    seed : int or None
        Seed of the draw; None uses the plant's seed.

    Examples
    --------
    >>> AsBuilt.nominal().mass_tolerance
    0.0
    """

    mass_tolerance: float = 0.03
    cog_tolerance: float = 0.020
    valve_mass: float = 0.0
    valve_position: tuple[float, float, float] | None = None
    inertia_tolerance: float = 0.0
    include_chassis: bool = False
    seed: int | None = None

    @classmethod
    def nominal(cls) -> AsBuilt:
        """The machine exactly as described (no perturbation, no extra mass)."""
        return cls(mass_tolerance=0.0, cog_tolerance=0.0, valve_mass=0.0)


@dataclass(frozen=True)
class Payload:
    """What hangs on the tool carrier: a tool (bucket, fork, clamp) and the load in/on it.

    Positions are in the tool-carrier frame K4 [m]; inertias are principal moments about the
    body's own CoG [kg m²]. ``None`` positions mean the machine description's payload frame.

    Parameters
    ----------
    name : str
        Label (``"bucket"``, ``"known_weight"``, ``"pallet_fork"``, …).
    mass : float
        Load mass m_payload [kg] (the quantity the weighing system reports).
    cog : tuple or None
        Load CoG in K4 [m].
    inertia : tuple
        Load principal moments (Ixx, Iyy, Izz) [kg m²].
    tool_mass : float
        Tool mass [kg] (part of what the loader carries; reported separately in the truth).
    tool_cog : tuple or None
        Tool CoG in K4 [m].
    tool_inertia : tuple
        Tool principal moments [kg m²].
    swing_length : float
        If > 0, the load hangs from a hinge about y at ``cog`` with its CoG ``swing_length``
        below the hinge (a swinging load) [m].
    swing_damping : float
        Hinge damping of the swinging load [N m s/rad].
    ground_clearance : float or None
        If given, the load rests on the ground when lowered: its bottom lies this far below its
        CoG [m] and a unilateral spring–damper (``ground_stiffness``, ``ground_damping``)
        carries it while the bottom is below the terrain (lift-off, thesis 5.5/5.6.1).
    ground_stiffness, ground_damping : float
        [N/m], [N s/m].
    """

    name: str = "none"
    mass: float = 0.0
    cog: tuple[float, float, float] | None = None
    inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tool_mass: float = 0.0
    tool_cog: tuple[float, float, float] | None = None
    tool_inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)
    swing_length: float = 0.0
    swing_damping: float = 20.0
    ground_clearance: float | None = None
    ground_stiffness: float = 2.0e6
    ground_damping: float = 4.0e4


def _box_inertia(mass: float, size) -> tuple[float, float, float]:
    a, b, c = size
    return (mass * (b * b + c * c) / 12, mass * (a * a + c * c) / 12, mass * (a * a + b * b) / 12)


def no_payload() -> Payload:
    """Nothing on the tool carrier (the empty loader of test configuration 4, thesis 5.4)."""
    return Payload()


def known_weight(mass: float, cog=None, size=(0.5, 0.8, 0.4)) -> Payload:
    """A known test weight mounted to the tool carrier (thesis 5.6: 306, 1024, 1524, 1724 kg).

    Parameters
    ----------
    mass : float
        Mass [kg].
    cog : tuple or None
        CoG in K4 [m]; None = the machine's payload frame.
    size : tuple
        Block dimensions for the inertia estimate [m].
    """
    return Payload("known_weight", float(mass), cog, _box_inertia(mass, size))


def bucket_load(fill: float = 1.0, load_capacity: float = 1000.0, bucket_mass: float = 0.0,
                cog=None, bucket_cog=None, size=(0.8, 1.9, 0.5)) -> Payload:
    """A bucket, full (``fill = 1``) or part-filled, with a bulk material load.

    Parameters
    ----------
    fill : float
        Filling degree [-] (0 … 1.2 heaped).
    load_capacity : float
        Load mass of a full bucket [kg].
    bucket_mass : float
        Mass of the empty bucket [kg] (0 when the bucket is part of the calibrated loader).
    cog, bucket_cog : tuple or None
        Load / bucket CoG in K4 [m]; None = the payload frame.
    size : tuple
        Load dimensions for the inertia estimate [m].
    """
    m = float(fill) * float(load_capacity)
    return Payload("bucket", m, cog, _box_inertia(m, size), float(bucket_mass), bucket_cog,
                   _box_inertia(bucket_mass, size))


def pallet_fork(load_mass: float = 65.0, load_x: float = 1.0, fork_mass: float = 242.0,
                fork_length: float = 4.0, height: float = 0.05) -> Payload:
    """A long pallet fork (242 kg) with a load on it (thesis 5.3, test configuration 3).

    The load sits on the tines at ``load_x`` along K4's x axis; test configuration 3 shifts it
    over ≈4 m (:func:`dynweisys.sim.scenarios.configuration_3`). The fork itself is counted
    as ``tool_mass`` with its CoG at a third of the tine length.

    Parameters
    ----------
    load_mass : float
        Load [kg] (thesis: 65 kg).
    load_x : float
        Load position along the fork, x in K4 [m].
    fork_mass, fork_length : float
        Fork mass [kg] and tine length [m].
    height : float
        z of the tines in K4 [m].
    """
    return Payload("pallet_fork", float(load_mass), (float(load_x), 0.0, height),
                   _box_inertia(load_mass, (0.4, 0.4, 0.4)), float(fork_mass),
                   (fork_length / 3.0, 0.0, height), _box_inertia(fork_mass, (fork_length, 1.0, 0.1)))


def bale_clamp(bale_mass: float = 350.0, clamp_mass: float = 280.0, bale_x: float = 0.9,
               diameter: float = 1.5) -> Payload:
    """A round bale in a bale clamp (a tool whose load CoG sits far ahead of the carrier).

    Parameters
    ----------
    bale_mass, clamp_mass : float
        Masses [kg].
    bale_x : float
        Bale centre, x in K4 [m].
    diameter : float
        Bale diameter [m] (inertia of a cylinder about its axis along y).
    """
    r = diameter / 2.0
    ib = (bale_mass * (3 * r * r + 1.2**2) / 12, bale_mass * r * r / 2, bale_mass * (3 * r * r + 1.2**2) / 12)
    return Payload("bale_clamp", float(bale_mass), (float(bale_x), 0.0, 0.1), ib, float(clamp_mass),
                   (0.35, 0.0, 0.1), _box_inertia(clamp_mass, (0.6, 1.6, 0.8)))


@dataclass(frozen=True)
class Bump:
    """A cosine-shaped bump (or pothole, negative ``height``) of the terrain.

    Parameters
    ----------
    x, y : float
        Centre in the world frame [m].
    height : float
        Peak height [m].
    length : float
        Base diameter [m].
    """

    x: float
    y: float = 0.0
    height: float = 0.05
    length: float = 0.5


@dataclass(frozen=True)
class Terrain:
    """Ground height z(x, y) [m]: a plane with slopes plus bumps.

    Parameters
    ----------
    slope_x : float
        Ground pitch: the ground rises towards +x with tan(slope_x) [rad] (the machine standing
        uphill forward when its heading is +x).
    slope_y : float
        Ground roll: rises towards +y with tan(slope_y) [rad].
    bumps : tuple of Bump
        Bumps and potholes.
    """

    slope_x: float = 0.0
    slope_y: float = 0.0
    bumps: tuple[Bump, ...] = ()

    def height(self, x, y):
        """Ground height at (x, y) [m] (arrays broadcast)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        z = x * math.tan(self.slope_x) + y * math.tan(self.slope_y)
        for b in self.bumps:
            r = np.hypot(x - b.x, y - b.y) / (b.length / 2.0)
            z = z + np.where(r < 1.0, b.height * 0.5 * (1.0 + np.cos(np.pi * np.minimum(r, 1.0))), 0.0)
        return z

    def height_and_gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z, ∂z/∂x, ∂z/∂y) at a few points (scalar loop; fast for the four tyres)."""
        tx, ty = math.tan(self.slope_x), math.tan(self.slope_y)
        n = len(x)
        z = np.empty(n)
        gx = np.full(n, tx)
        gy = np.full(n, ty)
        for i in range(n):
            xi, yi = float(x[i]), float(y[i])
            zi = xi * tx + yi * ty
            for b in self.bumps:
                half = 0.5 * b.length
                dx, dy = xi - b.x, yi - b.y
                rr = math.hypot(dx, dy)
                if rr < half:
                    r = rr / half
                    zi += b.height * 0.5 * (1.0 + math.cos(math.pi * r))
                    if rr > 1e-12:
                        dz = -b.height * 0.5 * math.pi * math.sin(math.pi * r) / (rr * half)
                        gx[i] += dz * dx
                        gy[i] += dz * dy
            z[i] = zi
        return z, gx, gy

    def gradient(self, x, y):
        """(∂z/∂x, ∂z/∂y) at (x, y) [-] (analytic)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        gx = np.full(np.broadcast(x, y).shape, math.tan(self.slope_x))
        gy = np.full(gx.shape, math.tan(self.slope_y))
        for b in self.bumps:
            half = b.length / 2.0
            dx, dy = x - b.x, y - b.y
            rr = np.hypot(dx, dy)
            r = rr / half
            inside = (r < 1.0) & (rr > 1e-12)
            # d/dr [h/2 (1 + cos(pi r))] = -h pi/2 sin(pi r); dr/dx = dx / (rr half)
            dz = np.where(inside, -b.height * 0.5 * np.pi * np.sin(np.pi * np.minimum(r, 1.0)), 0.0)
            safe = np.where(inside, rr * half, 1.0)
            gx = gx + np.where(inside, dz * dx / safe, 0.0)
            gy = gy + np.where(inside, dz * dy / safe, 0.0)
        return gx, gy


@dataclass(frozen=True)
class Tyres:
    """Tyre and ground-contact parameters beyond the machine description's VehicleSpec.

    Vertical: a unilateral spring–damper per tyre along the ground normal, the VehicleSpec's
    ``tyre_stiffness``/``tyre_damping``, free radius ``radius`` between axle point and ground.
    Horizontal: each contact point is tied by a spring–damper to an anchor on the ground that
    moves with the commanded travel speed (longitudinal tyre slip stiffness and drive-train
    compliance in one element; lateral: no slip). The horizontal force is limited to
    ``friction`` × normal force.

    Parameters
    ----------
    radius : float
        Unloaded distance from the axle point to the ground [m].
    horizontal_stiffness_ratio, horizontal_damping_ratio : float
        Horizontal stiffness and damping as multiples of the vertical ones [-].
    friction : float
        Tyre–ground friction coefficient μ [-].
    ballast_mass : float
        Rear ballast of the tractor [kg] (front-loader tractors carry rear ballast so that the
        rear axle keeps load with a raised payload; 0 = none).
    ballast_offset : float
        Ballast position behind the rear axle, at axle height [m].
    """

    radius: float = 0.75
    horizontal_stiffness_ratio: float = 1.0
    horizontal_damping_ratio: float = 2.0
    friction: float = 0.8
    ballast_mass: float = 800.0
    ballast_offset: float = 0.6


# ============================================================================ the model
def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product (faster than np.cross for small arrays)."""
    a = np.broadcast_to(a, b.shape)
    out = np.empty(b.shape)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


BEND_JOINTS = ("boom_bend", "tool_carrier_bend")
"""Names of the compliant hinges added by the ``elastic_deflection`` effect."""


def _add_elastic_joints(text: str, machine: MachineSpec, knee_fraction: float,
                        flex_tool_carrier: bool = True) -> str:
    """Split the boom and the tool carrier with compliant hinges (URDF level).

    Boom: a hinge about y at ``knee_fraction`` of the J1→J2 vector in the boom frame; every
    joint on the boom that lies beyond the knee (J2, linkage pivots) moves to the new link
    ``boom_tip`` (the boom's mass stays on the root part, 1 % goes to the tip). Tool carrier: a
    hinge at the J2 origin carries ``tool_carrier_flex``, to which the payload is attached (the
    tool deflecting under its load against the carrier, its pins and IMU); with
    ``flex_tool_carrier`` False that hinge is a fixed joint (rigid).
    """
    import xml.etree.ElementTree as ET

    root = ET.fromstring(text)
    joints = {j.get("name"): j for j in root.findall("joint")}
    links = {ln.get("name"): ln for ln in root.findall("link")}
    boom = joints[machine.j1].find("child").get("link")
    tc = joints[machine.j2].find("child").get("link")

    def xyz(j):
        o = j.find("origin")
        return np.array([float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()])

    def set_xyz(j, v):
        o = j.find("origin")
        if o is None:
            o = ET.SubElement(j, "origin")
        o.set("xyz", " ".join(f"{x:.9g}" for x in v))

    def small_link(name, like, frac):
        ln = ET.SubElement(root, "link", name=name)
        src = links[like].find("inertial")
        m = float(src.find("mass").get("value")) * frac if src is not None else 1.0
        ine = ET.SubElement(ln, "inertial")
        ET.SubElement(ine, "origin", xyz="0 0 0", rpy="0 0 0")
        ET.SubElement(ine, "mass", value=f"{m:.6g}")
        i = max(m * 0.01, 1e-4)
        ET.SubElement(ine, "inertia", ixx=f"{i:.6g}", ixy="0", ixz="0", iyy=f"{i:.6g}", iyz="0", izz=f"{i:.6g}")
        if src is not None:
            mass_el = src.find("mass")
            mass_el.set("value", f"{float(mass_el.get('value')) * (1 - frac):.9g}")

    def bend_joint(name, parent, child, origin, rigid=False):
        j = ET.SubElement(root, "joint", name=name, type="fixed" if rigid else "revolute")
        ET.SubElement(j, "parent", link=parent)
        ET.SubElement(j, "child", link=child)
        ET.SubElement(j, "origin", xyz=" ".join(f"{x:.9g}" for x in origin), rpy="0 0 0")
        ET.SubElement(j, "axis", xyz="0 1 0")
        ET.SubElement(j, "limit", lower="-0.2", upper="0.2", effort="1e9", velocity="10")

    j2 = xyz(joints[machine.j2])
    knee = knee_fraction * j2
    u = j2 / np.linalg.norm(j2)
    small_link("boom_tip", boom, 0.01)
    for j in list(joints.values()):
        par = j.find("parent")
        if par is not None and par.get("link") == boom and (xyz(j) - knee) @ u > 0.0:
            par.set("link", "boom_tip")
            set_xyz(j, xyz(j) - knee)
    bend_joint(BEND_JOINTS[0], boom, "boom_tip", knee)
    small_link("tool_carrier_flex", tc, 0.01)
    bend_joint(BEND_JOINTS[1], tc, "tool_carrier_flex", np.zeros(3), rigid=not flex_tool_carrier)
    return ET.tostring(root, encoding="unicode")


def _urdf_for_mujoco(path: Path, machine: MachineSpec | None = None, elastic: dict | None = None,
                     flex_tool_carrier: bool = True) -> str:
    text = path.read_text()
    if elastic:
        text = _add_elastic_joints(text, machine, float(elastic.get("knee_fraction", 0.6)), flex_tool_carrier)
    opts = '<mujoco><compiler fusestatic="false" discardvisual="true" balanceinertia="true"/></mujoco>'
    m = re.search(r"<robot\b[^>]*>", text)
    if m is None:
        raise ValueError(f"{path.name}: no <robot> element")
    return text[: m.end()] + opts + text[m.end():]


def _site_name(frame: str) -> str:
    return f"site_{frame}"


@dataclass
class Mechanics:
    """A compiled MuJoCo model of the machine with index maps (built by :func:`build_mechanics`).

    Attributes
    ----------
    machine : MachineSpec
        The nominal description.
    model, data : mujoco.MjModel, mujoco.MjData
        MuJoCo's model and workspace.
    as_built : dict
        The drawn perturbation per link: ``{link: {"mass_factor", "cog_offset"}}`` and the valve.
    payload : Payload
        The payload as built.
    tyres : Tyres
        Tyre parameters.
    """

    machine: MachineSpec
    model: mujoco.MjModel
    data: mujoco.MjData
    as_built: dict
    payload: Payload
    tyres: Tyres
    terrain: Terrain = field(default_factory=Terrain)
    gravity: float = STANDARD_GRAVITY

    def __post_init__(self):
        m = self.model
        self.chassis_body = m.body(self.machine_root).id
        ja = m.body_jntadr[self.chassis_body]
        self.fixed_base = bool(ja < 0 or m.jnt_type[ja] != mujoco.mjtJoint.mjJNT_FREE)
        self.free_qadr = -1 if self.fixed_base else int(m.jnt_qposadr[ja])
        self.free_vadr = -1 if self.fixed_base else int(m.jnt_dofadr[ja])
        self.joint_names = [m.joint(i).name for i in range(m.njnt) if m.jnt_type[i] != mujoco.mjtJoint.mjJNT_FREE]
        self.qadr = {n: int(m.jnt_qposadr[m.joint(n).id]) for n in self.joint_names}
        self.vadr = {n: int(m.jnt_dofadr[m.joint(n).id]) for n in self.joint_names}
        self.loader_joints = [n for n in self.joint_names if n != self.swing_joint]
        self.bend_joints: list[str] = []
        self.cyl_vadr = np.array([self.vadr[c.joint] for c in self.machine.cylinders])
        self.cyl_qadr = np.array([self.qadr[c.joint] for c in self.machine.cylinders])
        self.closure_sites = [(m.site(_site_name(c.frame_a)).id, m.site(_site_name(c.frame_b)).id)
                              for c in self.machine.closures]
        self.imu_sites = {s.name: m.site(_site_name(s.frame)).id for s in self.machine.imus}
        self.imu_bodies = {s.name: int(m.site_bodyid[self.imu_sites[s.name]]) for s in self.machine.imus}
        self.sensor_adr = {}
        for s in self.machine.imus:
            for kind in ("acc", "gyro"):
                sid = m.sensor(f"{s.name}_{kind}").id
                self.sensor_adr[(s.name, kind)] = int(m.sensor_adr[sid])
        self.load_body = m.body("payload_load").id
        self.tool_body = m.body("payload_tool").id if self.payload.tool_mass > 0 else -1
        self.tc_body = m.body(self._tc_link).id
        v = self.machine.vehicle
        xf, xr, yh = v.front_axle_x, v.front_axle_x - v.wheelbase, v.track / 2.0
        self.wheels_k2 = np.array([[xf, yh, v.axle_z], [xf, -yh, v.axle_z], [xr, yh, v.axle_z], [xr, -yh, v.axle_z]])
        self._wheels_list = self.wheels_k2.tolist()
        self.wheel_anchor = np.zeros((4, 2))
        self.tyre_force = np.zeros((4, 3))
        self.travel_speed = 0.0
        self._jac = np.zeros((3, m.nv))
        self._jac2 = np.zeros((3, m.nv))

    # -- names set by build_mechanics
    machine_root: str = "chassis"
    swing_joint: str = ""
    _tc_link: str = ""

    # ------------------------------------------------------------------ state access
    def joint_value(self, name: str) -> float:
        """Joint position [rad or m]."""
        return float(self.data.qpos[self.qadr[name]])

    @property
    def phi_bm(self) -> float:
        """Boom angle at J1 [rad] (boom up = negative)."""
        return self.joint_value(self.machine.j1)

    @property
    def phi_4(self) -> float:
        """Tool-carrier angle at J2 relative to the boom [rad]."""
        return self.joint_value(self.machine.j2)

    def strokes(self) -> np.ndarray:
        """Pin-to-pin length of every cylinder [m] (machine.cylinders order)."""
        return self.data.qpos[self.cyl_qadr].copy()

    def stroke_velocities(self) -> np.ndarray:
        """Stroke rate of every cylinder [m/s] (positive extending)."""
        return self.data.qvel[self.cyl_vadr].copy()

    def closure_error(self) -> float:
        """Largest distance between the two frames of a loop closure [m] (needs kinematics)."""
        sx = self.data.site_xpos
        return float(max(np.linalg.norm(sx[a] - sx[b]) for a, b in self.closure_sites))

    def chassis_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position of the K2 origin in the world [m], rotation matrix K2 → world)."""
        d = self.data
        return d.xpos[self.chassis_body].copy(), d.xmat[self.chassis_body].reshape(3, 3).copy()

    def gravity_k2(self) -> np.ndarray:
        """Gravity vector in the chassis frame K2 [m/s²]."""
        _, R = self.chassis_pose()
        return R.T @ np.array([0.0, 0.0, -self.gravity])

    # ------------------------------------------------------------------ payload changes
    def set_load(self, mass: float | None = None, cog_k4=None) -> None:
        """Change the load mass [kg] and/or its CoG in K4 [m] during a run (fill, dump, shift).

        For a swinging load the CoG given is the hinge position.
        """
        m = self.model
        b = self.load_body
        if mass is not None:
            old = float(m.body_mass[b])
            mass = max(float(mass), 0.0)
            if self.swing_joint and mass <= 0.0:
                mass = 1e-6  # a jointed body needs some mass
            scale = mass / old if old > 0 else 0.0
            if old > 0:
                m.body_inertia[b] *= scale
            else:
                m.body_inertia[b] = _box_inertia(mass, (0.5, 0.8, 0.4))
            m.body_mass[b] = mass
        if cog_k4 is not None:
            m.body_pos[b] = np.asarray(cog_k4, dtype=float)  # a swinging load: its hinge

    def apply_ground_support(self) -> float:
        """Vertical ground force on a load resting on the terrain (``Payload.ground_clearance``).

        Adds the force at the load's CoG to ``xfrc_applied`` and returns it [N] (0 when the
        load is lifted or has no ground contact model).
        """
        pl = self.payload
        if pl.ground_clearance is None or self.model.body_mass[self.load_body] <= 0:
            return 0.0
        d = self.data
        b = self.load_body
        c = d.xipos[b]
        zg = self.terrain.height_and_gradient((c[0],), (c[1],))[0][0]
        pen = float(zg) - (c[2] - pl.ground_clearance)
        if pen <= 0.0:
            return 0.0
        res = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, d, mujoco.mjtObj.mjOBJ_BODY, b, res, 0)
        # res: [angular, linear at the body frame origin]; the load body's origin is its CoG
        fz = max(pl.ground_stiffness * pen - pl.ground_damping * res[5], 0.0)
        d.xfrc_applied[b, 2] += fz
        return fz

    def load_mass(self) -> float:
        """Current load mass [kg]."""
        return float(self.model.body_mass[self.load_body])

    def load_cog_k4(self) -> np.ndarray:
        """Current load CoG in K4 [m] (from MuJoCo's kinematics, swinging loads included)."""
        d = self.data
        R = d.xmat[self.tc_body].reshape(3, 3)
        return R.T @ (d.xipos[self.load_body] - d.xpos[self.tc_body])

    # ------------------------------------------------------------------ closures
    def _closure_residual_and_jac(self, unknown_v: np.ndarray):
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        res, rows = [], []
        for a, b in self.closure_sites:
            res.append(d.site_xpos[a] - d.site_xpos[b])
            mujoco.mj_jacSite(m, d, self._jac, None, a)
            mujoco.mj_jacSite(m, d, self._jac2, None, b)
            rows.append((self._jac - self._jac2)[:, unknown_v])
        return np.concatenate(res), np.vstack(rows)

    def assemble(self, fixed: dict[str, float], guess: dict[str, float] | None = None,
                 tol: float = 1e-12, max_iter: int = 50) -> float:
        """Close every loop closure with the ``fixed`` joints held (Gauss–Newton in MuJoCo).

        Parameters
        ----------
        fixed : dict
            Joint name → value held fixed (e.g. J1 and J2, or the two functions' strokes).
        guess : dict, optional
            Starting values of other joints (e.g. from :meth:`LoaderModel.solve`); the present
            ``qpos`` otherwise.
        tol : float
            Closure tolerance [m].

        Returns
        -------
        float
            The remaining largest closure error [m].
        """
        d = self.data
        for n, v in (guess or {}).items():
            if n in self.qadr:
                d.qpos[self.qadr[n]] = v
        fixed = dict(fixed)
        for n in self.bend_joints:  # compliant hinges are set by the statics, not the closures
            fixed.setdefault(n, float(d.qpos[self.qadr[n]]))
        for n, v in fixed.items():
            d.qpos[self.qadr[n]] = v
        free = [n for n in self.loader_joints if n not in fixed]
        uq = np.array([self.qadr[n] for n in free])
        uv = np.array([self.vadr[n] for n in free])
        for _ in range(max_iter):
            r, J = self._closure_residual_and_jac(uv)
            if np.max(np.abs(r)) < tol:
                break
            dq = np.linalg.lstsq(J, -r, rcond=1e-10)[0]
            s = min(1.0, 0.3 / max(np.max(np.abs(dq)), 1e-300))
            d.qpos[uq] += s * dq
        mujoco.mj_kinematics(self.model, d)
        return self.closure_error()

    def closure_jacobian_loader(self) -> np.ndarray:
        """Constraint Jacobian of all closures w.r.t. the loader joint velocities (3 n_c, n_loader)."""
        uv = np.array([self.vadr[n] for n in self.loader_joints])
        return self._closure_residual_and_jac(uv)[1]

    # ------------------------------------------------------------------ statics
    def static_cylinder_forces(self) -> dict[str, float]:
        """Cylinder force per function (summed over its cylinders) that holds the present pose
        at rest against gravity [N], from MuJoCo's own model (the as-built one).

        Notes
        -----
        Virtual work on the constraint manifold: with N a basis of the null space of the
        closure Jacobian (loader joints, chassis held), Nᵀ (E F − τ_bias) = 0, where E maps a
        per-cylinder force of each function onto the stroke joints and τ_bias = MuJoCo's
        ``qfrc_bias`` at zero velocity (gravity; the chassis' orientation included). Payload
        bodies without joints are part of the tool carrier; a swinging load is taken hanging.
        """
        m, d = self.model, self.data
        fns = self.machine.functions
        nb = len(self.bend_joints)
        for _ in range(6 if nb else 1):
            qvel = d.qvel.copy()
            d.qvel[:] = 0.0
            mujoco.mj_forward(m, d)
            bias = d.qfrc_bias.copy()
            d.qvel[:] = qvel
            uv = np.array([self.vadr[n] for n in self.loader_joints])
            _, J = self._closure_residual_and_jac(uv)
            _, sv, vt = np.linalg.svd(J)
            rank = int(np.sum(sv > 1e-9 * sv[0]))
            N = vt[rank:].T  # (n_loader, n_dof)
            pos = {int(v): i for i, v in enumerate(uv)}
            E = np.zeros((len(uv), len(fns) + nb))
            for c in self.machine.cylinders:
                E[pos[self.vadr[c.joint]], fns.index(c.function)] = 1.0
            theta0 = np.array([d.qpos[self.qadr[n]] for n in self.bend_joints])
            k = np.array([m.jnt_stiffness[m.joint(n).id] for n in self.bend_joints])
            for i, n in enumerate(self.bend_joints):
                E[pos[self.vadr[n]], len(fns) + i] = -k[i]  # spring torque −k θ
            # unknowns: per-cylinder force of each function and the hinge angles θ (spring −k θ)
            x = np.linalg.lstsq(N.T @ E, N.T @ bias[uv], rcond=None)[0]
            f_cyl = x[:len(fns)]
            if nb == 0:
                break
            theta = x[len(fns):]
            if np.max(np.abs(theta - theta0)) < 1e-12:
                break
            fixed = {n: float(d.qpos[self.qadr[n]]) for n in (self.machine.j1, self.machine.j2)}
            for i, n in enumerate(self.bend_joints):
                fixed[n] = float(theta[i])
            self.assemble(fixed)
        return {fn: float(f_cyl[i] * len(self.machine.cylinders_of(fn))) for i, fn in enumerate(fns)}

    def set_bend_damping(self, damping_ratio: float) -> None:
        """Damping of the compliant hinges: c = 2 ζ sqrt(k M_jj) from MuJoCo's joint-space
        inertia at the present pose [N m s/rad]."""
        if not self.bend_joints:
            return
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        if hasattr(d, "qM"):
            mujoco.mj_fullM(m, M, d.qM)
        else:
            mujoco.mj_fullM(m, d, M)
        for n in self.bend_joints:
            j = m.joint(n).id
            v = self.vadr[n]
            m.dof_damping[v] = 2.0 * damping_ratio * math.sqrt(m.jnt_stiffness[j] * M[v, v])

    # ------------------------------------------------------------------ tyres
    def wheel_points(self) -> np.ndarray:
        """World positions of the four axle points (front left, front right, rear left, rear right) [m]."""
        p, R = self.chassis_pose()
        return p + self.wheels_k2 @ R.T

    def reset_wheel_anchors(self, preload: np.ndarray | None = None) -> None:
        """Put the horizontal tyre anchors under the present contact points (+ ``preload`` [m])."""
        self.wheel_anchor = self.wheel_points()[:, :2].copy()
        if preload is not None:
            self.wheel_anchor += preload

    def apply_tyre_forces(self, dt: float) -> np.ndarray:
        """Compute the tyre forces at the present state and put them into ``xfrc_applied``.

        Moves the horizontal anchors by the commanded ``travel_speed`` [m/s] × ``dt`` [s]
        along the heading first. Returns the (4, 3) world forces [N].
        """
        d = self.data
        if self.fixed_base:
            return self.tyre_force
        v = self.machine.vehicle
        t = self.tyres
        cb = self.chassis_body
        px, py, pz = d.xpos[cb].tolist()
        R = d.xmat[cb].tolist()  # row-major 3x3 (K2 → world)
        cx, cy, cz = d.xipos[cb].tolist()
        va = self.free_vadr
        vx, vy, vz, w0, w1, w2 = d.qvel[va:va + 6].tolist()
        # MuJoCo free joint: world linear velocity of the body origin, body-frame angular velocity
        wx = R[0] * w0 + R[1] * w1 + R[2] * w2
        wy = R[3] * w0 + R[4] * w1 + R[5] * w2
        wz = R[6] * w0 + R[7] * w1 + R[8] * w2
        hn = math.hypot(R[0], R[3])
        hx, hy = R[0] / hn, R[3] / hn  # heading (K2 x projected on the ground plane)
        lx, ly = -hy, hx
        ts = self.travel_speed
        if ts != 0.0 and dt > 0.0:
            self.wheel_anchor[:, 0] += ts * dt * hx
            self.wheel_anchor[:, 1] += ts * dt * hy
        k, c = v.tyre_stiffness, v.tyre_damping
        kh, ch = k * t.horizontal_stiffness_ratio, c * t.horizontal_damping_ratio
        mu, r0 = t.friction, t.radius
        pts = []
        for i in range(4):
            a0, a1, a2 = self._wheels_list[i]
            rx = R[0] * a0 + R[1] * a1 + R[2] * a2
            ry = R[3] * a0 + R[4] * a1 + R[5] * a2
            rz = R[6] * a0 + R[7] * a1 + R[8] * a2
            pts.append((px + rx, py + ry, pz + rz, rx, ry, rz))
        zg, gxs, gys = self.terrain.height_and_gradient([q[0] for q in pts], [q[1] for q in pts])
        fsum = [0.0, 0.0, 0.0]
        tsum = [0.0, 0.0, 0.0]
        f = self.tyre_force
        anc = self.wheel_anchor
        for i in range(4):
            qx, qy, qz, rx, ry, rz = pts[i]
            gx, gy = float(gxs[i]), float(gys[i])
            inv = 1.0 / math.sqrt(1.0 + gx * gx + gy * gy)
            nx, ny, nz = -gx * inv, -gy * inv, inv
            # velocity of the axle point: v_origin + ω × r
            ux = vx + wy * rz - wz * ry
            uy = vy + wz * rx - wx * rz
            uz = vz + wx * ry - wy * rx
            comp = r0 - (qz - float(zg[i])) * nz  # free radius − height above ground (normal)
            fn = 0.0
            if comp > 0.0:
                fn = max(k * comp - c * (ux * nx + uy * ny + uz * nz), 0.0)
            ex, ey = anc[i, 0] - qx, anc[i, 1] - qy
            f_lon = kh * (ex * hx + ey * hy) - ch * (ux * hx + uy * hy - ts)
            f_lat = kh * (ex * lx + ey * ly) - ch * (ux * lx + uy * ly)
            fh = math.hypot(f_lon, f_lat)
            lim = mu * fn
            if fh > lim:
                sc = lim / fh if fh > 0 else 0.0
                f_lon *= sc
                f_lat *= sc
            fx = fn * nx + f_lon * hx + f_lat * lx
            fy = fn * ny + f_lon * hy + f_lat * ly
            fz = fn * nz
            f[i, 0], f[i, 1], f[i, 2] = fx, fy, fz
            # the contact point lies below the axle point, along the normal
            dn = r0 - max(comp, 0.0)
            ax_, ay_, az_ = qx - dn * nx - cx, qy - dn * ny - cy, qz - dn * nz - cz
            fsum[0] += fx
            fsum[1] += fy
            fsum[2] += fz
            tsum[0] += ay_ * fz - az_ * fy
            tsum[1] += az_ * fx - ax_ * fz
            tsum[2] += ax_ * fy - ay_ * fx
        d.xfrc_applied[cb, :3] = fsum
        d.xfrc_applied[cb, 3:] = tsum
        return f

    def settle_chassis(self, iterations: int = 30) -> None:
        """Place the chassis (height, pitch, roll) where the tyres carry the machine at rest.

        Solves vertical force and pitch/roll moment balance of the whole machine (the loader
        held at its present joint values) by Newton iteration on MuJoCo's kinematics.
        """
        m, d = self.model, self.data
        if self.fixed_base:
            mujoco.mj_forward(m, d)
            return
        qa = self.free_qadr
        total_mass = float(np.sum(m.body_mass))
        x0, y0 = d.qpos[qa], d.qpos[qa + 1]
        yaw = 0.0

        def resid(p):
            z, pitch, roll = p
            d.qpos[qa:qa + 3] = [x0, y0, z]
            quat = np.zeros(4)
            mujoco.mju_euler2Quat(quat, np.array([roll, pitch, yaw]), "XYZ")
            d.qpos[qa + 3:qa + 7] = quat
            d.qvel[:] = 0.0
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            self.reset_wheel_anchors()  # no horizontal tyre forces on level ground
            f = self.apply_tyre_forces(0.0)
            com = d.subtree_com[0]
            w = np.array([0.0, 0.0, -total_mass * self.gravity])
            fz = f[:, 2].sum() + w[2]
            pts = self.wheel_points()
            mom = _cross(pts - com, f).sum(axis=0)
            return np.array([fz / (total_mass * self.gravity), mom[0] / 1e4, mom[1] / 1e4])

        v = self.machine.vehicle
        z_guess = self.tyres.radius - v.axle_z - total_mass * self.gravity / (4 * v.tyre_stiffness)
        p = np.array([z_guess + float(self.terrain.height(x0, y0)), -self.terrain.slope_x, self.terrain.slope_y])
        self.reset_wheel_anchors()
        for _ in range(iterations):
            r = resid(p)
            if np.max(np.abs(r)) < 1e-10:
                break
            J = np.zeros((3, 3))
            for k in range(3):
                dp = np.zeros(3)
                dp[k] = 1e-6
                J[:, k] = (resid(p + dp) - r) / 1e-6
            p = p - np.linalg.solve(J, r)
        resid(p)
        # the horizontal anchors carry the downhill force of a slope: preload them
        self.reset_wheel_anchors()
        gx, gy = self.terrain.gradient(x0, y0)
        # downhill force −m g ∇z / |n| on the machine, carried equally by the four tyre springs
        f_down = -total_mass * self.gravity * np.array([gx, gy]) / np.sqrt(1 + gx * gx + gy * gy)
        kh = v.tyre_stiffness * self.tyres.horizontal_stiffness_ratio
        self.reset_wheel_anchors(np.tile(-f_down / (4 * kh), (4, 1)))
        mujoco.mj_forward(m, d)

    # ------------------------------------------------------------------ IMUs
    def imu_true(self) -> dict[str, dict[str, np.ndarray]]:
        """True IMU quantities in sensor axes after a step (state of the step's start).

        Returns
        -------
        dict
            IMU name → ``{"acc": specific force a − g (3,) [m/s²], "gyro": ω (3,) [rad/s],
            "dgyro": angular acceleration (3,) [rad/s²]}``.
        """
        m, d = self.model, self.data
        out = {}
        res = np.zeros(6)
        for s in self.machine.imus:
            a = self.sensor_adr[(s.name, "acc")]
            g = self.sensor_adr[(s.name, "gyro")]
            mujoco.mj_objectAcceleration(m, d, mujoco.mjtObj.mjOBJ_SITE, self.imu_sites[s.name], res, 1)
            out[s.name] = {"acc": d.sensordata[a:a + 3].copy(), "gyro": d.sensordata[g:g + 3].copy(),
                           "dgyro": res[:3].copy()}
        return out


def build_mechanics(machine: MachineSpec | str | Path, as_built: AsBuilt | None = None,
                    payload: Payload | None = None, terrain: Terrain | None = None,
                    tyres: Tyres | None = None, timestep: float = 1e-3, seed: int | None = 0,
                    solref: tuple[float, float] = (0.002, 1.0),
                    solimp: tuple[float, ...] = (0.9999, 0.9999, 0.001, 0.5, 2.0),
                    iterations: int = 100, joint_damping: float = 0.0,
                    fixed_base: bool = False, elastic: dict | None = None) -> Mechanics:
    """Build the plant's MuJoCo model from a machine description.

    Parameters
    ----------
    machine : MachineSpec or path
        The machine description (URDF with ``<dynweisys>``).
    as_built : AsBuilt, optional
        Perturbation (default :meth:`AsBuilt.nominal`).
    payload : Payload, optional
        What hangs on the tool carrier (default none).
    terrain : Terrain, optional
        Ground (default flat).
    tyres : Tyres, optional
        Tyre parameters (default :class:`Tyres`).
    timestep : float
        MuJoCo step [s].
    seed : int or None
        Seed of the as-built draw when ``as_built.seed`` is None.
    solref, solimp : tuple
        Constraint softness of the loop closures (MuJoCo's solref/solimp); the defaults keep
        the closure error below 0.1 mm under the loads of a 2 t loader.
    iterations : int
        Constraint solver iterations (Newton solver).
    joint_damping : float
        Viscous damping on every passive revolute joint [N m s/rad] (0 = none; bearing friction
        is applied by the plant).
    fixed_base : bool
        Weld the chassis to the world (no tyres): for tests of the loader alone.
    elastic : dict, optional
        Elastic deflection (``boom_stiffness``, ``tool_carrier_stiffness`` [N m/rad],
        ``damping_ratio`` [-], optional ``knee_fraction`` [-]): compliant hinges
        :data:`BEND_JOINTS` in the boom and between tool carrier and payload (see
        :func:`_add_elastic_joints`); None = rigid.

    Returns
    -------
    Mechanics
    """
    spec_m = machine if isinstance(machine, MachineSpec) else read_machine_spec(machine)
    as_built = AsBuilt.nominal() if as_built is None else as_built
    payload = Payload() if payload is None else payload
    terrain = Terrain() if terrain is None else terrain
    tyres = Tyres() if tyres is None else tyres
    if spec_m.vehicle is None:
        raise ValueError(f"machine {spec_m.name!r} declares no <vehicle>: the plant needs the carrier")
    flex_tc = True
    if elastic:
        # the tool-carrier hinge carries only the payload: with a light payload its frequency
        # sqrt(k / I) would exceed what the explicit step resolves (ω dt < 0.3); keep it rigid then
        pc = np.asarray(payload.cog if payload.cog is not None else (0.5, 0.0, 0.0), dtype=float)
        i_pl = payload.mass * (pc[0] ** 2 + pc[2] ** 2) + payload.inertia[1]
        if payload.tool_mass > 0:
            tcg = np.asarray(payload.tool_cog if payload.tool_cog is not None else pc, dtype=float)
            i_pl += payload.tool_mass * (tcg[0] ** 2 + tcg[2] ** 2) + payload.tool_inertia[1]
        flex_tc = i_pl >= float(elastic["tool_carrier_stiffness"]) * (timestep / 0.3) ** 2
    spec = mujoco.MjSpec.from_string(_urdf_for_mujoco(Path(spec_m.urdf_path), spec_m, elastic, flex_tc))
    root = spec.worldbody.first_body()
    root_name = root.name
    if not fixed_base:
        root.add_freejoint(name="chassis_free")

    # ---- as built
    rng = np.random.default_rng(as_built.seed if as_built.seed is not None else seed)
    drawn: dict = {"links": {}}
    moving = [b for b in spec.bodies if b.name not in ("world",) and b.mass > 0]
    for b in sorted(moving, key=lambda b: b.name):
        if b.name == root_name and not as_built.include_chassis:
            continue
        fm = 1.0 + rng.uniform(-as_built.mass_tolerance, as_built.mass_tolerance)
        dc = rng.uniform(-as_built.cog_tolerance, as_built.cog_tolerance, 3)
        if as_built.mass_tolerance == 0.0:
            fm = 1.0
        if as_built.cog_tolerance == 0.0:
            dc = np.zeros(3)
        fi = 1.0 + rng.uniform(-as_built.inertia_tolerance, as_built.inertia_tolerance)
        if as_built.inertia_tolerance == 0.0:
            fi = 1.0
        b.mass = b.mass * fm
        b.inertia = np.asarray(b.inertia) * fm * fi
        b.ipos = np.asarray(b.ipos) + dc
        drawn["links"][b.name] = {"mass_factor": float(fm), "cog_offset": [float(x) for x in dc],
                                  "inertia_factor": float(fi)}
    boom = spec.body(_boom_link(spec_m))
    if as_built.valve_mass > 0:
        pos = boom.ipos if as_built.valve_position is None else as_built.valve_position
        boom.add_body(name="valve_block", pos=np.asarray(pos, dtype=float), ipos=[0.0, 0.0, 0.0],
                      mass=as_built.valve_mass, inertia=_box_inertia(as_built.valve_mass, (0.3, 0.3, 0.2)),
                      explicitinertial=True)
        drawn["valve"] = {"mass": as_built.valve_mass, "position_k3": [float(x) for x in np.asarray(pos)]}

    # ---- rear ballast on the chassis (behind the rear axle, from the VehicleSpec)
    if tyres.ballast_mass > 0:
        v = spec_m.vehicle
        root.add_body(name="rear_ballast", ipos=[0.0, 0.0, 0.0], explicitinertial=True,
                      pos=[v.front_axle_x - v.wheelbase - tyres.ballast_offset, 0.0, v.axle_z],
                      mass=tyres.ballast_mass, inertia=_box_inertia(tyres.ballast_mass, (0.4, 1.2, 0.6)))

    # ---- payload on the tool carrier
    tc_name = _tc_link(spec_m)
    pl_default = _frame_in_link(spec, spec_m.payload_frame, tc_name)
    tc = spec.body("tool_carrier_flex") if elastic else spec.body(tc_name)
    load_cog = np.asarray(payload.cog if payload.cog is not None else pl_default, dtype=float)
    if payload.tool_mass > 0:
        tcog = np.asarray(payload.tool_cog if payload.tool_cog is not None else pl_default, dtype=float)
        tc.add_body(name="payload_tool", pos=tcog, ipos=[0.0, 0.0, 0.0], mass=payload.tool_mass,
                    inertia=np.maximum(payload.tool_inertia, 1e-6), explicitinertial=True)
    swing = ""
    if payload.swing_length > 0:
        lb = tc.add_body(name="payload_load", pos=load_cog, mass=max(payload.mass, 1e-6),
                         ipos=[0.0, 0.0, -payload.swing_length],
                         inertia=np.maximum(payload.inertia, 1e-6), explicitinertial=True)
        lb.add_joint(name="payload_swing", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0],
                     damping=[payload.swing_damping, 0.0, 0.0])
        swing = "payload_swing"
    else:
        tc.add_body(name="payload_load", pos=load_cog, ipos=[0.0, 0.0, 0.0], mass=payload.mass,
                    inertia=np.asarray(payload.inertia, dtype=float), explicitinertial=True)

    # ---- sites for closures and IMUs
    frames = {c.frame_a for c in spec_m.closures} | {c.frame_b for c in spec_m.closures}
    frames |= {s.frame for s in spec_m.imus}
    for f in sorted(frames):
        spec.body(f).add_site(name=_site_name(f), pos=[0, 0, 0])
    for c in spec_m.closures:
        eq = spec.add_equality(type=mujoco.mjtEq.mjEQ_CONNECT, objtype=mujoco.mjtObj.mjOBJ_SITE,
                               name1=_site_name(c.frame_a), name2=_site_name(c.frame_b), name=f"closure_{c.name}")
        eq.solref = list(solref)
        eq.solimp = list(solimp)
    for s in spec_m.imus:
        spec.add_sensor(name=f"{s.name}_acc", type=mujoco.mjtSensor.mjSENS_ACCELEROMETER,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname=_site_name(s.frame))
        spec.add_sensor(name=f"{s.name}_gyro", type=mujoco.mjtSensor.mjSENS_GYRO,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname=_site_name(s.frame))

    # ---- joints: passive revolute joints unlimited, independent joints unlimited (the
    # cylinders' stroke limits are the end stops)
    stroke_joints = {c.joint for c in spec_m.cylinders}
    for j in spec.joints:
        if j.type == mujoco.mjtJoint.mjJNT_FREE or j.name == swing:
            continue
        if elastic and j.name in BEND_JOINTS:
            k = float(elastic["boom_stiffness"] if j.name == BEND_JOINTS[0] else elastic["tool_carrier_stiffness"])
            j.stiffness = [k, 0.0, 0.0]
            j.springref = 0.0
            j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
            continue
        if j.name not in stroke_joints:
            j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
            j.damping = [joint_damping, 0.0, 0.0]
        else:  # hard end stops (a soft limit would let 100 kN push the rod centimetres past it)
            j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            j.solref_limit = list(solref)
            j.solimp_limit = list(solimp)

    # ---- options
    o = spec.option
    o.timestep = timestep
    o.gravity = [0.0, 0.0, -STANDARD_GRAVITY]
    o.integrator = mujoco.mjtIntegrator.mjINT_EULER
    o.solver = mujoco.mjtSolver.mjSOL_NEWTON
    o.iterations = iterations
    o.tolerance = 1e-12
    o.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    model = spec.compile()
    data = mujoco.MjData(model)
    mech = Mechanics(spec_m, model, data, drawn, payload, tyres, terrain, STANDARD_GRAVITY,
                     machine_root=root_name, swing_joint=swing, _tc_link=tc_name)
    mech.bend_joints = [n for n in BEND_JOINTS if elastic and n in mech.qadr]
    # start from the description's assembly hints
    for n, v in spec_m.assembly_q.items():
        if n in mech.qadr:
            data.qpos[mech.qadr[n]] = v
    mujoco.mj_kinematics(model, data)
    return mech


def _boom_link(m: MachineSpec) -> str:
    """The child link of J1 (the boom) from the URDF."""
    return _child_of(m, m.j1)


def _tc_link(m: MachineSpec) -> str:
    """The child link of J2 (the tool carrier) from the URDF."""
    return _child_of(m, m.j2)


def _child_of(m: MachineSpec, joint: str) -> str:
    import xml.etree.ElementTree as ET

    root = ET.parse(m.urdf_path).getroot()
    for j in root.findall("joint"):
        if j.get("name") == joint:
            return j.find("child").get("link")
    raise KeyError(joint)


def _frame_in_link(spec: mujoco.MjSpec, frame: str, link: str) -> np.ndarray:
    """Position of body ``frame`` in body ``link`` (walking up fixed-joint children) [m]."""
    b = spec.body(frame)
    pos = np.zeros(3)
    while b.name != link:
        q = np.asarray(b.quat, dtype=float)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, q)
        pos = np.asarray(b.pos, dtype=float) + R.reshape(3, 3) @ pos
        b = b.parent
        if b.name == "world":
            raise ValueError(f"frame {frame!r} is not on link {link!r}")
    return pos

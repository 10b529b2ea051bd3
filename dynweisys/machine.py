"""Machine description: a URDF plus the ``<dynweisys>`` extension element.

The URDF is a plain kinematic tree that every standard parser (Pinocchio, yourdfpy, MuJoCo)
accepts. Everything a tree cannot say is declared in one extension element ``<dynweisys>``
directly under ``<robot>``; standard parsers skip unknown elements. It declares

- ``<independent j1="…" j2="…"/>``: the two main joints (boom at J1, tool carrier at J2),
- ``<closure name frame_a frame_b axis/>``: loop closures (two frames that coincide; a
  revolute pin about ``axis``), each giving two constraint rows in the plane of motion,
- ``<cylinder name joint function …/>``: hydraulic cylinders (a prismatic joint whose value is
  the pin-to-pin length in m) with the diameters of thesis Table A.5,
- ``<imu name frame mount_angle axes/>``: IMU frames (thesis Table A.4),
- ``<payload frame/>``: the assumed payload point on the tool carrier (thesis 4.2.2.1),
- ``<assembly …>`` hints: passive joint values at one reference pose (the branch of the
  closed chains), and ``<reduced_model box_height/>`` for eq. A.13,
- ``<vehicle …/>`` and ``<machine capacity …/>``: facts about the carrier machine.

Units: SI throughout (m, rad, kg, N, Pa).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "MachineDescriptionError",
    "CylinderSpec",
    "ImuSpec",
    "ClosureSpec",
    "VehicleSpec",
    "MachineSpec",
    "read_machine_spec",
    "reference_urdf",
    "machine_urdfs",
]


class MachineDescriptionError(ValueError):
    """The machine description (URDF or its ``<dynweisys>`` extension) is malformed."""


@dataclass(frozen=True)
class CylinderSpec:
    """A hydraulic differential cylinder (thesis 4.1.1, Table A.5).

    Parameters
    ----------
    name : str
        Cylinder name (e.g. ``boom_cyl_l``).
    joint : str
        The URDF prismatic joint whose value is the pin-to-pin length [m].
    function : str
        Hydraulic function the cylinder belongs to (``"boom"`` or ``"bucket"``). Cylinders of one
        function share the pressures p_A and p_B.
    piston_diameter, rod_diameter : float
        D_piston, D_rod [m].
    piston_seal_inner_diameter, rod_seal_outer_diameter : float
        Seal diameters used for the seal loads of eq. 4.7 [m].
    stroke_min, stroke_max : float
        Pin-to-pin length at the end stops [m].
    """

    name: str
    joint: str
    function: str
    piston_diameter: float
    rod_diameter: float
    piston_seal_inner_diameter: float
    rod_seal_outer_diameter: float
    stroke_min: float
    stroke_max: float

    @property
    def area_a(self) -> float:
        """Piston-side area A_A = π/4 D_piston² [m²] (eq. 4.3)."""
        return math.pi / 4.0 * self.piston_diameter**2

    @property
    def area_b(self) -> float:
        """Rod-side annulus A_B = π/4 (D_piston² − D_rod²) [m²] (eq. 4.3)."""
        return math.pi / 4.0 * (self.piston_diameter**2 - self.rod_diameter**2)

    @property
    def area_seal_piston(self) -> float:
        """Piston-seal area π/4 (D_piston² − D_seal,inner²) [m²] (eq. 4.7, fig. 4.9)."""
        return math.pi / 4.0 * (self.piston_diameter**2 - self.piston_seal_inner_diameter**2)

    @property
    def area_seal_rod(self) -> float:
        """Rod-seal area π/4 (D_seal,outer² − D_rod²) [m²] (eq. 4.7)."""
        return math.pi / 4.0 * (self.rod_seal_outer_diameter**2 - self.rod_diameter**2)

    @property
    def ratio(self) -> float:
        """Cylinder ratio α = A_A / A_B [-] (eq. A.17)."""
        return self.area_a / self.area_b


@dataclass(frozen=True)
class ImuSpec:
    """An inertial measurement unit (thesis 2.5, Table A.4).

    ``frame`` is a URDF link fixed to ``link`` at the IMU position whose axes are the sensor
    axes. ``mount_angle`` φ_mount [rad] is read from that fixed joint's pitch (rpy = 0, −φ_mount,
    0): a vector measured in sensor axes is ``R_y(-mount_angle) @ v`` in part axes, so that the
    gravity direction angles add as in eq. 3.4 (φ_mount + φ_acc,KS = φ_acc,K). ``axes`` lists what the unit
    measures, from ``ax ay az`` (specific force) and ``gx gy gz`` (angular rate); the thesis'
    units measure ``ax az gy`` (+``gz`` on S2) and derive the y angular acceleration.
    """

    name: str
    frame: str
    link: str
    mount_angle: float
    axes: tuple[str, ...]


@dataclass(frozen=True)
class ClosureSpec:
    """A loop closure: ``frame_a`` and ``frame_b`` coincide; a pin about ``axis`` (in frame_a)."""

    name: str
    frame_a: str
    frame_b: str
    axis: tuple[float, float, float]


@dataclass(frozen=True)
class VehicleSpec:
    """The carrier machine (tractor) the loader is mounted on; used by the plant simulator.

    Nominal facts a machine maker knows, not calibration results; the carrier's mass, CoG and
    inertia are the URDF root link's. ``front_axle_x``/``axle_z`` locate the front axle in the
    chassis frame K2 [m]; stiffness [N/m] and damping [N s/m] are per tyre.
    """

    wheelbase: float
    track: float
    front_axle_x: float
    axle_z: float
    tyre_stiffness: float
    tyre_damping: float


@dataclass
class MachineSpec:
    """Everything the ``<dynweisys>`` extension of a URDF declares (see module docstring)."""

    urdf_path: Path
    name: str
    j1: str
    j2: str
    closures: list[ClosureSpec]
    cylinders: list[CylinderSpec]
    imus: list[ImuSpec]
    payload_frame: str
    capacity: float
    box_height: float
    assembly_q: dict[str, float]
    vehicle: VehicleSpec | None = None
    extra: dict[str, str] = field(default_factory=dict)

    def cylinders_of(self, function: str) -> list[CylinderSpec]:
        """Cylinders of one hydraulic function (``"boom"``/``"bucket"``)."""
        return [c for c in self.cylinders if c.function == function]

    @property
    def functions(self) -> list[str]:
        """Hydraulic functions in declaration order (e.g. ``["boom", "bucket"]``)."""
        out: list[str] = []
        for c in self.cylinders:
            if c.function not in out:
                out.append(c.function)
        return out

    def imu(self, name: str) -> ImuSpec:
        for s in self.imus:
            if s.name == name:
                return s
        raise KeyError(f"machine {self.name!r} declares no IMU {name!r}")


def _floats(text: str | None, n: int, what: str) -> tuple[float, ...]:
    if text is None:
        raise MachineDescriptionError(f"{what}: missing value")
    try:
        vals = tuple(float(v) for v in text.split())
    except ValueError as exc:
        raise MachineDescriptionError(f"{what}: {text!r} is not {n} numbers") from exc
    if len(vals) != n or not all(np.isfinite(vals)):
        raise MachineDescriptionError(f"{what}: {text!r} is not {n} finite numbers")
    return vals


def _attr(el: ET.Element, key: str, where: str) -> str:
    val = el.get(key)
    if val is None or val == "":
        raise MachineDescriptionError(f"{where}: attribute {key!r} is missing")
    return val


def _fattr(el: ET.Element, key: str, where: str, positive: bool = False) -> float:
    val = _floats(_attr(el, key, where), 1, f"{where} {key}")[0]
    if positive and val <= 0:
        raise MachineDescriptionError(f"{where}: {key}={val} must be positive")
    return val


def read_machine_spec(urdf_path: str | Path) -> MachineSpec:
    """Read the ``<dynweisys>`` extension of a URDF and check it against the tree.

    Raises
    ------
    MachineDescriptionError
        If the file is not XML, has no ``<robot>`` root or no ``<dynweisys>`` element, or an
        element names a joint, link or frame the URDF does not have.
    """
    path = Path(urdf_path)
    if not path.is_file():
        raise MachineDescriptionError(f"no machine description at {path}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise MachineDescriptionError(f"{path.name}: not well-formed XML: {exc}") from exc
    if root.tag != "robot":
        raise MachineDescriptionError(f"{path.name}: root element is <{root.tag}>, not <robot>")
    links = {el.get("name") for el in root.findall("link")}
    joints = {el.get("name"): el for el in root.findall("joint")}
    ext = root.find("dynweisys")
    if ext is None:
        raise MachineDescriptionError(
            f"{path.name}: no <dynweisys> element; a URDF needs one to declare J1/J2, the loop "
            "closures, the cylinders and the IMUs (see docs/own_machine.md)"
        )

    ind = ext.find("independent")
    if ind is None:
        raise MachineDescriptionError(f"{path.name}: <dynweisys> lacks <independent j1 j2>")
    j1, j2 = _attr(ind, "j1", "<independent>"), _attr(ind, "j2", "<independent>")
    for j in (j1, j2):
        if j not in joints:
            raise MachineDescriptionError(f"{path.name}: independent joint {j!r} not in the URDF")
        if joints[j].get("type") not in ("revolute", "continuous"):
            raise MachineDescriptionError(f"{path.name}: independent joint {j!r} is not revolute")

    closures = []
    for el in ext.findall("closure"):
        where = f"<closure name={el.get('name')!r}>"
        fa, fb = _attr(el, "frame_a", where), _attr(el, "frame_b", where)
        for f in (fa, fb):
            if f not in links:
                raise MachineDescriptionError(f"{path.name}: {where} names frame {f!r}, no such link")
        axis = _floats(el.get("axis", "0 1 0"), 3, f"{where} axis")
        closures.append(ClosureSpec(_attr(el, "name", "<closure>"), fa, fb, axis))
    if not closures:
        raise MachineDescriptionError(f"{path.name}: <dynweisys> declares no <closure>")

    cylinders = []
    for el in ext.findall("cylinder"):
        where = f"<cylinder name={el.get('name')!r}>"
        joint = _attr(el, "joint", where)
        if joint not in joints or joints[joint].get("type") != "prismatic":
            raise MachineDescriptionError(f"{path.name}: {where} joint {joint!r} is not a prismatic joint")
        c = CylinderSpec(
            name=_attr(el, "name", "<cylinder>"),
            joint=joint,
            function=_attr(el, "function", where),
            piston_diameter=_fattr(el, "piston_diameter", where, True),
            rod_diameter=_fattr(el, "rod_diameter", where, True),
            piston_seal_inner_diameter=_fattr(el, "piston_seal_inner_diameter", where, True),
            rod_seal_outer_diameter=_fattr(el, "rod_seal_outer_diameter", where, True),
            stroke_min=_fattr(el, "stroke_min", where, True),
            stroke_max=_fattr(el, "stroke_max", where, True),
        )
        if not c.rod_diameter < c.piston_diameter:
            raise MachineDescriptionError(f"{path.name}: {where} rod diameter ≥ piston diameter")
        if not c.stroke_min < c.stroke_max:
            raise MachineDescriptionError(f"{path.name}: {where} stroke_min ≥ stroke_max")
        cylinders.append(c)
    if not cylinders:
        raise MachineDescriptionError(f"{path.name}: <dynweisys> declares no <cylinder>")

    imus = []
    for el in ext.findall("imu"):
        where = f"<imu name={el.get('name')!r}>"
        frame = _attr(el, "frame", where)
        if frame not in links:
            raise MachineDescriptionError(f"{path.name}: {where} frame {frame!r} is not a link")
        fixj = next((j for j in joints.values()
                     if j.find("child") is not None and j.find("child").get("link") == frame), None)
        if fixj is None or fixj.get("type") != "fixed":
            raise MachineDescriptionError(f"{path.name}: {where} frame {frame!r} needs a fixed joint")
        org = fixj.find("origin")
        rpy = _floats(org.get("rpy", "0 0 0") if org is not None else "0 0 0", 3, f"{where} rpy")
        if abs(rpy[0]) > 1e-9 or abs(rpy[2]) > 1e-9:
            raise MachineDescriptionError(f"{path.name}: {where} sensor axes may only pitch about y")
        parent = fixj.find("parent").get("link")
        axes = tuple(_attr(el, "axes", where).split())
        bad = [a for a in axes if a not in ("ax", "ay", "az", "gx", "gy", "gz")]
        if bad:
            raise MachineDescriptionError(f"{path.name}: {where} unknown axes {bad}")
        imus.append(ImuSpec(_attr(el, "name", "<imu>"), frame, parent, -rpy[1], axes))

    pl = ext.find("payload")
    if pl is None or pl.get("frame") not in links:
        raise MachineDescriptionError(f"{path.name}: <dynweisys> needs <payload frame=…> naming a link")
    mach = ext.find("machine")
    capacity = _fattr(mach, "capacity", "<machine>", True) if mach is not None else float("nan")
    red = ext.find("reduced_model")
    box_height = _fattr(red, "box_height", "<reduced_model>", True) if red is not None else 0.0

    assembly = {}
    asm = ext.find("assembly")
    if asm is not None:
        for el in asm.findall("q"):
            j = _attr(el, "joint", "<assembly><q>")
            if j not in joints:
                raise MachineDescriptionError(f"{path.name}: assembly hint for unknown joint {j!r}")
            assembly[j] = _fattr(el, "value", f"<assembly><q joint={j!r}>")

    vehicle = None
    veh = ext.find("vehicle")
    if veh is not None:
        w = "<vehicle>"
        vehicle = VehicleSpec(
            wheelbase=_fattr(veh, "wheelbase", w, True),
            track=_fattr(veh, "track", w, True),
            front_axle_x=_fattr(veh, "front_axle_x", w),
            axle_z=_fattr(veh, "axle_z", w),
            tyre_stiffness=_fattr(veh, "tyre_stiffness", w, True),
            tyre_damping=_fattr(veh, "tyre_damping", w, True),
        )
    return MachineSpec(
        urdf_path=path,
        name=root.get("name", path.stem),
        j1=j1,
        j2=j2,
        closures=closures,
        cylinders=cylinders,
        imus=imus,
        payload_frame=pl.get("frame"),
        capacity=capacity,
        box_height=box_height,
        assembly_q=assembly,
        vehicle=vehicle,
    )


def _repo_dir(name: str) -> Path:
    here = Path(__file__).resolve().parent
    for cand in (here.parent / name, here / "data" / name):
        if cand.is_dir():
            return cand
    raise FileNotFoundError(f"cannot find the {name}/ folder next to the dynweisys package")


def machine_urdfs() -> list[Path]:
    """All machine descriptions bundled under ``urdf/``."""
    return sorted(_repo_dir("urdf").glob("*.urdf"))


def reference_urdf() -> Path:
    """The bundled reference loader: John Deere 683 NSL (``urdf/jd683_nsl.urdf``)."""
    return _repo_dir("urdf") / "jd683_nsl.urdf"

"""Helpers shared by the URDF generators in this folder (text output of links, joints, inertials)."""

from __future__ import annotations

import math

import numpy as np


def tri(a: float, b: float, c: float) -> float:
    """Angle opposite side c in a triangle with sides a, b, c (law of cosines)."""
    return math.acos((a * a + b * b - c * c) / (2 * a * b))


def rot(v, e):
    """Rotate the side-view vector v = (x, z) by the elevation angle e."""
    c, s = math.cos(e), math.sin(e)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def elev(v) -> float:
    """Elevation atan2(z, x) of a side-view vector."""
    return math.atan2(v[1], v[0])


def fmt(*v) -> str:
    return " ".join(f"{x:.10g}" if abs(x) > 1e-12 else "0" for x in v)


def inertial(m, cog, ixx, iyy, izz, note="") -> str:
    c = f"    <!-- {note} -->\n" if note else ""
    return (
        f"{c}    <inertial>\n      <origin xyz=\"{fmt(*cog)}\" rpy=\"0 0 0\"/>\n      <mass value=\"{m:.6g}\"/>\n"
        f"      <inertia ixx=\"{ixx:.6g}\" ixy=\"0\" ixz=\"0\" iyy=\"{iyy:.6g}\" iyz=\"0\" izz=\"{izz:.6g}\"/>\n    </inertial>\n"
    )


def link(name, inert="", visual="") -> str:
    return f"  <link name=\"{name}\">\n{inert}{visual}  </link>\n"


def joint(name, jtype, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=(0, 1, 0), limit=None) -> str:
    s = f"  <joint name=\"{name}\" type=\"{jtype}\">\n    <parent link=\"{parent}\"/>\n    <child link=\"{child}\"/>\n"
    s += f"    <origin xyz=\"{fmt(*xyz)}\" rpy=\"{fmt(*rpy)}\"/>\n"
    if jtype != "fixed":
        s += f"    <axis xyz=\"{fmt(*axis)}\"/>\n"
    if limit is not None:
        s += f"    <limit lower=\"{limit[0]:.6g}\" upper=\"{limit[1]:.6g}\" effort=\"1e6\" velocity=\"10\"/>\n"
    s += "  </joint>\n"
    return s


def xz(v2, y=0.0):
    return (float(v2[0]), y, float(v2[1]))


def cyl_visual(length, radius, rgba) -> str:
    return (
        f"    <visual>\n      <origin xyz=\"{length / 2:.4g} 0 0\" rpy=\"0 1.5708 0\"/>\n"
        f"      <geometry><cylinder radius=\"{radius}\" length=\"{length:.4g}\"/></geometry>\n"
        f"      <material name=\"c{rgba.replace(' ', '_')}\"><color rgba=\"{rgba}\"/></material>\n    </visual>\n"
    )




def close_extension(hints: dict[str, float]) -> str:
    """The ``<assembly>`` hints, the end of the ``<dynweisys>`` element and of ``<robot>``."""
    lines = ["    <assembly>\n"]
    lines += [f"      <q joint=\"{k}\" value=\"{v:.9f}\"/>\n" for k, v in hints.items()]
    lines.append("    </assembly>\n  </dynweisys>\n</robot>\n")
    return "".join(lines)

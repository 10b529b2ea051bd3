"""Hand-derived planar formulas of a non-self-levelling front loader (reference implementation).

The thesis computes strokes and cylinder levers with the law of cosines and the law of sines
(3.8, 3.9, 4.1.3). This module implements those formulas for the topology of thesis fig. 4.2:
boom cylinder between chassis and boom, bucket cylinder between boom and the IO pin of a four-bar
(J2 — O-link pivot — IO pin — I-link — K pin on the tool carrier). It reads the pin positions
with yourdfpy, so it shares neither parser nor mathematics with :class:`dynweisys.model.LoaderModel`
and serves as its test reference. It is not used by the estimator.

Angles in the side view are elevations (atan2(z, x)); φ_BM and φ_4 keep the project's sign
(positive turns +x towards −z), so a point at elevation θ in K3 lies at θ − φ_BM in K2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .machine import MachineDescriptionError, read_machine_spec

__all__ = ["FrontLoaderGeometry"]


def _xz(T) -> np.ndarray:
    return np.array([T[0, 3], T[2, 3]])


def _elev(v) -> float:
    return math.atan2(v[1], v[0])


def _cross_y(a, b) -> float:
    """y component of (a_x, 0, a_z) × (b_x, 0, b_z)."""
    return a[1] * b[0] - a[0] * b[1]


def _cos_law_angle(a: float, b: float, c: float) -> float:
    """Angle opposite side c (law of cosines)."""
    return math.acos(max(-1.0, min(1.0, (a * a + b * b - c * c) / (2 * a * b))))


@dataclass(frozen=True)
class FrontLoaderGeometry:
    """Pin positions of a non-self-levelling front loader in the side view (x, z) [m].

    Attributes
    ----------
    base_k2 : boom-cylinder base pin in K2 (|base| = A).
    mount_k3 : boom-cylinder mount on the boom in K3 (|mount| = B).
    j2_k3 : J2 in K3 (|J2| = N).
    o_pivot_k3 : O-link pivot on the boom in K3 (|pivot − J2| = P).
    bucket_base_k3 : bucket-cylinder base in K3 (|base − pivot| = R).
    kpin_k4 : I-link pin on the tool carrier in K4 (|kpin| = K).
    o_len, i_len : O-link (pivot → IO pin) and I-link lengths O, I.
    branch : +1 or −1, side of the line O-pivot → K pin on which the IO pin lies.
    """

    base_k2: np.ndarray
    mount_k3: np.ndarray
    j2_k3: np.ndarray
    o_pivot_k3: np.ndarray
    bucket_base_k3: np.ndarray
    kpin_k4: np.ndarray
    o_len: float
    i_len: float
    branch: int

    # ------------------------------------------------------------ construction from a URDF
    @classmethod
    def from_urdf(cls, urdf_path: str | Path) -> FrontLoaderGeometry:
        """Read the pins from a URDF with yourdfpy (topology of thesis fig. 4.2).

        Raises
        ------
        MachineDescriptionError
            The machine does not have the non-self-levelling front-loader topology.
        """
        import yourdfpy

        spec = read_machine_spec(urdf_path)
        robot = yourdfpy.URDF.load(str(urdf_path), build_scene_graph=False, load_meshes=False)
        by_child = {j.child: j for j in robot.robot.joints}
        joints = {j.name: j for j in robot.robot.joints}

        def fixed_chain(link):
            """(first non-fixed ancestor link, accumulated transform link -> that ancestor)."""
            T = np.eye(4)
            while link in by_child and by_child[link].type == "fixed":
                j = by_child[link]
                T = j.origin @ T
                link = j.parent
            return link, T

        def partner(frame):
            for c in spec.closures:
                if c.frame_a == frame:
                    return c.frame_b
                if c.frame_b == frame:
                    return c.frame_a
            raise MachineDescriptionError(f"no closure involves frame {frame!r}")

        def rod_eye(cyl):
            rod = joints[cyl.joint].child
            for c in spec.closures:
                for f in (c.frame_a, c.frame_b):
                    if fixed_chain(f)[0] == rod:
                        return f
            raise MachineDescriptionError(f"no closure frame on the rod of {cyl.name!r}")

        boom = joints[spec.j1].child
        carrier = joints[spec.j2].child
        root = joints[spec.j1].parent
        bm = spec.cylinders_of("boom")[0] if spec.cylinders_of("boom") else None
        bu = spec.cylinders_of("bucket")[0] if spec.cylinders_of("bucket") else None
        if bm is None or bu is None:
            raise MachineDescriptionError("the reference needs a 'boom' and a 'bucket' function")
        base_j = by_child[joints[bm.joint].parent]
        if base_j.parent != root:
            raise MachineDescriptionError("boom cylinder base is not on the chassis (self-levelling?)")
        mount_link, T_mount = fixed_chain(partner(rod_eye(bm)))
        if mount_link != boom:
            raise MachineDescriptionError("boom cylinder rod does not meet the boom")
        bbase_j = by_child[joints[bu.joint].parent]
        if bbase_j.parent != boom:
            raise MachineDescriptionError("bucket cylinder base is not on the boom")
        io = partner(rod_eye(bu))
        o_link, T_io = fixed_chain(io)
        o_j = by_child[o_link]
        if o_j.parent != boom:
            raise MachineDescriptionError("the O-link does not pivot on the boom")
        others = [c for c in spec.closures if io in (c.frame_a, c.frame_b) and rod_eye(bu) not in (c.frame_a, c.frame_b)]
        if not others:
            raise MachineDescriptionError("no I-link closure at the IO pin")
        i_end = others[0].frame_a if others[0].frame_b == io else others[0].frame_b
        i_link, T_iend = fixed_chain(i_end)
        i_j = by_child[i_link]
        if i_j.parent != carrier:
            raise MachineDescriptionError("the I-link is not pinned to the tool carrier")
        geo = dict(
            base_k2=_xz(base_j.origin),
            mount_k3=_xz(T_mount),
            j2_k3=_xz(joints[spec.j2].origin),
            o_pivot_k3=_xz(o_j.origin),
            bucket_base_k3=_xz(bbase_j.origin),
            kpin_k4=_xz(i_j.origin),
            o_len=float(np.linalg.norm(_xz(T_io))),
            i_len=float(np.linalg.norm(_xz(T_iend))),
        )
        # branch from the assembly hints (part of the machine description)
        q = spec.assembly_q
        beta = q[o_j.name]  # O-link joint angle; IO pin direction in K3 = elevation −beta (+ offset)
        io_hint = geo["o_pivot_k3"] + np.array([[math.cos(-beta), -math.sin(-beta)],
                                               [math.sin(-beta), math.cos(-beta)]]) @ _xz(T_io)
        err = {b: np.linalg.norm(cls(**geo, branch=b)._linkage(q[spec.j1], q[spec.j2])["io"] - io_hint) for b in (1, -1)}
        return cls(**geo, branch=min(err, key=err.get))

    # ------------------------------------------------------------ dimensions of Table A.3
    @property
    def A(self) -> float:
        return float(np.linalg.norm(self.base_k2))

    @property
    def B(self) -> float:
        return float(np.linalg.norm(self.mount_k3))

    @property
    def N(self) -> float:
        return float(np.linalg.norm(self.j2_k3))

    @property
    def P(self) -> float:
        return float(np.linalg.norm(self.o_pivot_k3 - self.j2_k3))

    @property
    def R(self) -> float:
        return float(np.linalg.norm(self.bucket_base_k3 - self.o_pivot_k3))

    @property
    def K(self) -> float:
        return float(np.linalg.norm(self.kpin_k4))

    # ------------------------------------------------------------ eq. 3.20
    def phi_ab(self, phi_bm: float) -> float:
        """Angle φ_AB at J1 between the base pin and the boom mount [rad] (3.8)."""
        return (_elev(self.mount_k3) - phi_bm) - _elev(self.base_k2)

    def boom_stroke(self, phi_bm: float) -> float:
        """Z1 = sqrt(A² + B² − 2AB cos φ_AB) (eq. 3.20) [m]."""
        A, B = self.A, self.B
        return math.sqrt(A * A + B * B - 2 * A * B * math.cos(self.phi_ab(phi_bm)))

    def boom_torque(self, phi_bm: float, force: float) -> float:
        """TQ1 = −F A B sin(φ_AB) / Z1 (eqs. 4.12–4.14) [N m]; F > 0 pushes."""
        return -force * self.A * self.B * math.sin(self.phi_ab(phi_bm)) / self.boom_stroke(phi_bm)

    # ------------------------------------------------------------ eqs. 3.21–3.23
    def _linkage(self, phi_bm: float, phi_4: float) -> dict:
        """Bucket four-bar by the law of cosines (3.9): positions in K3."""
        c, s = math.cos(-phi_4), math.sin(-phi_4)
        kpin = self.j2_k3 + np.array([c * self.kpin_k4[0] - s * self.kpin_k4[1], s * self.kpin_k4[0] + c * self.kpin_k4[1]])
        P, K, O, I = self.P, self.K, self.o_len, self.i_len
        # angle at J2 between J2->pivot and J2->kpin, then H (eq. 3.22)
        phi_kp = _elev(self.o_pivot_k3 - self.j2_k3) - _elev(kpin - self.j2_k3)
        H = math.sqrt(K * K + P * P - 2 * K * P * math.cos(phi_kp))
        if not abs(O - I) <= H <= O + I:
            raise ValueError(f"four-bar does not assemble: H = {H:.4f} m outside [|O−I|, O+I]")
        # eq. 3.23: angles at the O pivot
        phi_hp = _cos_law_angle(P, H, K)  # between pivot->J2 and pivot->kpin
        phi_ho = _cos_law_angle(O, H, I)  # between pivot->kpin and pivot->IO
        th_k = _elev(kpin - self.o_pivot_k3)
        th_io = th_k + self.branch * phi_ho
        io = self.o_pivot_k3 + O * np.array([math.cos(th_io), math.sin(th_io)])
        return {"kpin": kpin, "io": io, "H": H, "phi_hp": phi_hp, "phi_ho": phi_ho}

    def bucket_stroke(self, phi_bm: float, phi_4: float) -> float:
        """Z2 = sqrt(O² + R² − 2 R O cos φ_RO) (eq. 3.21) [m]."""
        lk = self._linkage(phi_bm, phi_4)
        phi_ro = abs(_elev(self.bucket_base_k3 - self.o_pivot_k3) - _elev(lk["io"] - self.o_pivot_k3))
        O, R = self.o_len, self.R
        return math.sqrt(O * O + R * R - 2 * R * O * math.cos(phi_ro))

    def bucket_torque(self, phi_bm: float, phi_4: float, force: float) -> float:
        """TQ2 = −F sin(φ_Z2O)/sin(φ_IO) · K sin(φ_IK) (eqs. 4.15–4.17) [N m].

        The magnitudes are the thesis' law-of-sines terms; the sign follows from the direction of
        the I-link force on the tool carrier (F > 0 pushes).
        """
        lk = self._linkage(phi_bm, phi_4)
        io, kpin, op, cb, j2 = lk["io"], lk["kpin"], self.o_pivot_k3, self.bucket_base_k3, self.j2_k3

        def ang(u, v):
            return math.acos(max(-1.0, min(1.0, (u @ v) / (np.linalg.norm(u) * np.linalg.norm(v)))))

        phi_z2o = ang(cb - io, op - io)
        phi_io = ang(kpin - io, op - io)
        phi_ik = ang(io - kpin, j2 - kpin)
        magnitude = force * math.sin(phi_z2o) / math.sin(phi_io) * self.K * math.sin(phi_ik)
        # sign: O-link balance about its pivot gives the I-link force f·w on the O-link, the
        # carrier receives −f·w at the K pin
        u = (io - cb) / np.linalg.norm(io - cb)
        w = (io - kpin) / np.linalg.norm(io - kpin)
        f = -force * _cross_y(io - op, u) / _cross_y(io - op, w)
        tq = _cross_y(kpin - j2, -f * w)
        return math.copysign(abs(magnitude), tq)

"""The loader model: URDF → Pinocchio, loop-closure solve, reduction to J1 and J2.

A loader is a kinematic tree (the URDF) plus loop closures (declared in its ``<dynweisys>``
element, see :mod:`dynweisys.machine`). Two joints are independent: the boom at J1 (φ_BM) and the
tool carrier at J2 (φ_4, so φ_BU = φ_BM + φ_4, thesis 3). Every other joint is passive and
follows from the closures. This module solves the closures and reduces generalized forces of the
full tree to torques at J1 and J2 by virtual work: with q̇ = S(q) [φ̇_BM, φ̇_4]ᵀ,

    TQ = Sᵀ τ                                   (virtual work; thesis 4.1.3 and 4.2 in one map)

so cylinder forces (τ at the prismatic joints) give the static model's TQ_meas and the RNEA
torques of the loader's motion give the multi-body model's TQ_model with the same map. The
mechanism must be planar (all joint and closure axes parallel to J1's); its bodies are 3-D (left
and right parts at ±y), so roll acts physically.

Conventions (DESIGN §4): angles about +y, positive turns +x towards −z (boom *up* is negative
φ_BM); torques are generalized forces at J1/J2 about +y [N m]; a cylinder force is positive when
it pushes (extends the prismatic joint) [N]. SI units.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from .machine import MachineDescriptionError, MachineSpec, read_machine_spec, reference_urdf

__all__ = [
    "GRAVITY",
    "LoaderModel",
    "ReducedModel",
    "UnreachablePoseError",
]

GRAVITY = 9.80665
"""Standard gravity [m/s²]."""

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class UnreachablePoseError(ValueError):
    """A pose or stroke outside the reachable range, or a linkage that cannot be assembled."""


@dataclass(frozen=True)
class ReducedModel:
    """Reduced multi-body model of thesis 4.6.1 at one pose.

    Attributes
    ----------
    m_sum : float
        Sum of all loader part masses m_Sum [kg] (Table A.2, "reduced model").
    r_cog_sum : ndarray (3,)
        Merged centre of gravity r_cogSum in K3 [m] (eq. 4.49): the point at which m_Sum under
        any static specific force f gives the same [TQ1 − TQ2]_y as all parts (eq. 4.50).
    theta_sum : float
        Θ_Sum of eq. 4.47 / A.13 [kg m²] (box estimate).
    l_cog_sum, phi_cog_sum : float
        Polar form of r_cogSum (eq. 4.49): r = l [cos φ, 0, −sin φ] [m, rad].
    """

    m_sum: float
    r_cog_sum: np.ndarray
    theta_sum: float

    @property
    def l_cog_sum(self) -> float:
        return float(np.hypot(self.r_cog_sum[0], self.r_cog_sum[2]))

    @property
    def phi_cog_sum(self) -> float:
        return float(np.arctan2(-self.r_cog_sum[2], self.r_cog_sum[0]))


def rot_y(phi: float) -> np.ndarray:
    """R_y(φ) of eq. 2.4: maps coordinates of a frame turned by φ about +y to its parent."""
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


class LoaderModel:
    """A loader's closed-chain kinematics and dynamics on top of Pinocchio.

    Parameters
    ----------
    urdf_path : str or Path, optional
        Machine description (URDF with a ``<dynweisys>`` element). Default: the bundled
        reference loader, :func:`dynweisys.machine.reference_urdf`.

    Attributes
    ----------
    spec : MachineSpec
        What the ``<dynweisys>`` element declares.
    model : pinocchio.Model
        Fixed-base model; the chassis (K2) is the universe frame.
    model_ff : pinocchio.Model
        The same tree on a free-flyer root (for RNEA with base motion).
    independent, passive : list[int]
        Velocity indices (in ``model``) of J1, J2 and of the passive joints.

    Raises
    ------
    MachineDescriptionError
        Malformed URDF, an unplanar mechanism, closures that do not give as many constraint rows
        as there are passive joints, or a closure that cannot be assembled at the reference pose.

    Examples
    --------
    >>> lm = LoaderModel()
    >>> s = lm.strokes(0.0, 0.3)
    >>> round(s["boom"], 3) > 0.9
    True
    """

    def __init__(self, urdf_path: str | Path | None = None):
        path = Path(urdf_path) if urdf_path is not None else reference_urdf()
        self.spec: MachineSpec = read_machine_spec(path)
        try:
            self.model = pin.buildModelFromUrdf(str(path))
            self.model_ff = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
        except (RuntimeError, ValueError) as exc:  # urdfdom parse errors surface as RuntimeError
            raise MachineDescriptionError(f"{path.name}: Pinocchio cannot read the URDF: {exc}") from exc
        m = self.model
        if m.nq != m.nv:
            raise MachineDescriptionError(
                f"{path.name}: only revolute and prismatic joints are supported (nq={m.nq}, nv={m.nv})"
            )
        self.data = m.createData()
        self.data_ff = self.model_ff.createData()
        self._jid = {m.names[i]: i for i in range(1, m.njoints)}
        self._vidx = {n: m.joints[i].idx_v for n, i in self._jid.items()}
        self.independent = [self._vidx[self.spec.j1], self._vidx[self.spec.j2]]
        self.passive = [i for i in range(m.nv) if i not in self.independent]
        # closures
        self._fa, self._fb = [], []
        for c in self.spec.closures:
            for f in (c.frame_a, c.frame_b):
                if not m.existFrame(f):
                    raise MachineDescriptionError(f"{path.name}: closure {c.name!r}: no frame {f!r}")
            self._fa.append(m.getFrameId(c.frame_a))
            self._fb.append(m.getFrameId(c.frame_b))
        # plane of motion: orthonormal basis perpendicular to J1's axis (in K2)
        q_ref = self._assembly_guess()
        pin.forwardKinematics(m, self.data, q_ref)
        axis = self._joint_axis_world(self._jid[self.spec.j1], path.name)[0]
        self._check_planar(axis, q_ref, path.name)
        e1 = np.cross(axis, [0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.cross(axis, [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(e1, axis)
        self._E = np.vstack([e1, e2])  # (2, 3) projection onto the plane of motion
        self.axis = axis
        nrows = 2 * len(self.spec.closures)
        if nrows != len(self.passive):
            raise MachineDescriptionError(
                f"{path.name}: {len(self.spec.closures)} closures give {nrows} constraint rows but the tree "
                f"has {len(self.passive)} passive joints; every passive joint must be fixed by the closures"
            )
        # cylinders
        self._cyl_v = {c.name: self._vidx[c.joint] for c in self.spec.cylinders}
        self.functions = self.spec.functions
        self._j_memo = None
        # solve the reference pose to check that the linkage assembles
        try:
            self._q_ref = self._newton(q_ref.copy())
        except UnreachablePoseError as exc:
            raise MachineDescriptionError(
                f"{path.name}: the closed chains do not assemble at the reference pose: {exc}"
            ) from exc
        self._q_last = self._q_ref.copy()
        self._memo = None  # (phi_bm, phi_4, limits checked, q) of the last solve
        self._s_memo: tuple[bytes, np.ndarray] | None = None  # (q bytes, S) of the last reduction
        self._j_memo: tuple[bytes, np.ndarray] | None = None  # (q bytes, constraint Jacobian) of the last Newton
        jm = self.model
        self.limits = {
            n: (float(jm.lowerPositionLimit[jm.joints[i].idx_q]), float(jm.upperPositionLimit[jm.joints[i].idx_q]))
            for n, i in self._jid.items()
        }
        self._payload_fid = m.getFrameId(self.spec.payload_frame)
        self._j2_child_mass = float(m.inertias[self._jid[self.spec.j2]].mass)
        self.m_sum = float(sum(m.inertias[i].mass for i in range(1, m.njoints)))

    # ------------------------------------------------------------------ set-up helpers
    def _assembly_guess(self) -> np.ndarray:
        q = pin.neutral(self.model)
        for name, val in self.spec.assembly_q.items():
            if name in self._jid:
                q[self.model.joints[self._jid[name]].idx_q] = val
        return q

    def _joint_axis_world(self, i: int, fname: str) -> tuple[np.ndarray, bool]:
        """(axis in K2, is_revolute) of 1-dof joint i from its motion subspace at the current q."""
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, self._assembly_guess())
        col = pin.getJointJacobian(m, d, i, pin.ReferenceFrame.LOCAL)[:, m.joints[i].idx_v]
        revolute = bool(np.linalg.norm(col[3:]) > 1e-12)
        if revolute and np.linalg.norm(col[:3]) > 1e-12:
            raise MachineDescriptionError(f"{fname}: joint {m.names[i]!r} is neither revolute nor prismatic")
        ax = d.oMi[i].rotation @ (col[3:] if revolute else col[:3])
        return ax / np.linalg.norm(ax), revolute

    def _check_planar(self, axis: np.ndarray, q: np.ndarray, fname: str) -> None:
        m = self.model
        for i in range(1, m.njoints):
            a, revolute = self._joint_axis_world(i, fname)
            if revolute:  # parallel to J1
                if abs(abs(a @ axis) - 1.0) > 1e-9:
                    raise MachineDescriptionError(
                        f"{fname}: joint {m.names[i]!r} is not parallel to J1: the mechanism must be planar"
                    )
            else:
                if abs(a @ axis) > 1e-9:
                    raise MachineDescriptionError(
                        f"{fname}: prismatic joint {m.names[i]!r} does not lie in the plane of motion"
                    )

    # ------------------------------------------------------------------ closures
    def _set_independent(self, q: np.ndarray, phi_bm: float, phi_4: float) -> None:
        q[self.model.joints[self._jid[self.spec.j1]].idx_q] = phi_bm
        q[self.model.joints[self._jid[self.spec.j2]].idx_q] = phi_4

    def closure_residual(self, q: np.ndarray, out_of_plane: bool = False) -> np.ndarray:
        """Loop-closure residual: in-plane position differences frame_a − frame_b [m].

        Returns (2 n_closures,) rows, or with ``out_of_plane`` (n_closures,) distances along the
        axis of motion (which the planar reduction does not solve and must be zero by design).
        """
        pin.framesForwardKinematics(self.model, self.data, q)
        d = [self.data.oMf[a].translation - self.data.oMf[b].translation for a, b in zip(self._fa, self._fb, strict=True)]
        if out_of_plane:
            return np.array([x @ self.axis for x in d])
        return np.concatenate([self._E @ x for x in d])

    def constraint_jacobian(self, q: np.ndarray) -> np.ndarray:
        """Jacobian of :meth:`closure_residual` with respect to all joint velocities (2m, nv)."""
        return self._residual_and_jacobian(q)[1]

    def _residual_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, q)  # includes the forward kinematics
        pin.updateFramePlacements(m, d)
        rows, res = [], []
        for a, b in zip(self._fa, self._fb, strict=True):
            ja = pin.getFrameJacobian(m, d, a, _LWA)[:3]
            jb = pin.getFrameJacobian(m, d, b, _LWA)[:3]
            rows.append(self._E @ (ja - jb))
            res.append(self._E @ (d.oMf[a].translation - d.oMf[b].translation))
        return np.concatenate(res), np.vstack(rows)

    def _newton(self, q: np.ndarray, tol: float = 1e-12, max_iter: int = 40) -> np.ndarray:
        pas = self.passive
        qpas = np.array(pas)  # nq == nv: q index == v index for 1-dof joints
        for _ in range(max_iter):
            r, J = self._residual_and_jacobian(q)
            if np.max(np.abs(r)) < tol:
                self._j_memo = (q.tobytes(), J)
                return q
            try:
                dq = np.linalg.solve(J[:, pas], -r)
            except np.linalg.LinAlgError as exc:
                raise UnreachablePoseError("closure Jacobian is singular (linkage at a dead point)") from exc
            step = 1.0
            if np.max(np.abs(dq)) > 0.5:
                step = 0.5 / np.max(np.abs(dq))
            q[qpas] += step * dq
        r = self.closure_residual(q)
        if np.max(np.abs(r)) < 1e-9:
            return q
        worst = int(np.argmax(np.abs(r))) // 2
        raise UnreachablePoseError(
            f"closure {self.spec.closures[worst].name!r} does not close (residual {np.max(np.abs(r)):.3g} m)"
        )

    def _check_range(self, name: str, value: float, what: str) -> None:
        lo, hi = self.limits[name]
        if not (np.isfinite(value) and lo - 1e-9 <= value <= hi + 1e-9):
            raise UnreachablePoseError(f"{what} {value:.6g} is outside the range [{lo:.6g}, {hi:.6g}] of joint {name!r}")

    def solve(self, phi_bm: float, phi_4: float, q_guess: np.ndarray | None = None,
              check_limits: bool = True) -> np.ndarray:
        """All joint positions for the independent coordinates (φ_BM, φ_4).

        Newton iteration on the passive joints from a warm start (the last solution or
        ``q_guess``), with continuation from the reference pose when that fails, so the branch of
        every closed chain stays the one the machine description's assembly hints define.

        Parameters
        ----------
        phi_bm, phi_4 : float
            Boom angle at J1 and tool-carrier angle at J2 [rad].
        q_guess : ndarray, optional
            Starting point (full configuration).
        check_limits : bool
            Raise when a joint (e.g. a cylinder stroke) leaves its URDF limits.

        Returns
        -------
        ndarray (nq,)
            The full configuration with every closure closed to 1e-12 m.

        Raises
        ------
        UnreachablePoseError
            The pose is outside J1/J2's range, a cylinder would leave its stroke range, or the
            linkage cannot be assembled.
        """
        if check_limits:
            self._check_range(self.spec.j1, phi_bm, "boom angle phi_bm")
            self._check_range(self.spec.j2, phi_4, "tool-carrier angle phi_4")
        else:
            # without the limit check a pose may lie somewhat beyond the end stops, but never far
            # outside the joint ranges (and never non-finite): the continuation would not end
            for name, val in ((self.spec.j1, phi_bm), (self.spec.j2, phi_4)):
                lo, hi = self.limits[name]
                if not (np.isfinite(val) and lo - 1.0 <= val <= hi + 1.0):
                    raise UnreachablePoseError(f"pose value {val!r} of joint {name!r} is far outside [{lo:.4g}, {hi:.4g}]")
        memo = self._memo
        if q_guess is None and memo is not None and memo[0] == phi_bm and memo[1] == phi_4 and (memo[2] or not check_limits):
            return memo[3].copy()
        start = (q_guess if q_guess is not None else self._q_last).copy()
        try:
            q = self._walk(start, phi_bm, phi_4)
        except UnreachablePoseError:
            q = self._walk(self._q_ref.copy(), phi_bm, phi_4)
        if check_limits:
            for c in self.spec.cylinders:
                self._check_range(c.joint, float(q[self._cyl_v[c.name]]), f"stroke of {c.name}")
        self._q_last = q.copy()
        self._memo = (phi_bm, phi_4, check_limits, q.copy())
        return q

    def _walk(self, q: np.ndarray, phi_bm: float, phi_4: float, max_step: float = 0.05) -> np.ndarray:
        """Newton continuation from q to (φ_BM, φ_4) in steps of at most ``max_step`` rad, so the
        solution stays on the branch of the start (a far jump can land on the other branch of
        a four-bar)."""
        i1, i2 = self.independent
        a0, b0 = q[i1], q[i2]
        n = max(1, int(np.ceil(max(abs(phi_bm - a0), abs(phi_4 - b0)) / max_step)))
        if n > 400:
            raise UnreachablePoseError(f"pose ({phi_bm:.4g}, {phi_4:.4g}) is too far from the last solution")
        step = np.array([phi_bm - a0, phi_4 - b0]) / n
        for t in np.linspace(0.0, 1.0, n + 1)[1:]:
            self._predict(q, step)
            self._set_independent(q, a0 + t * (phi_bm - a0), b0 + t * (phi_4 - b0))
            q = self._newton(q)
        return q

    def _predict(self, q: np.ndarray, step: np.ndarray) -> None:
        """First-order predictor of the continuation: move the passive joints of a closed q along
        the tangent S (q̇_p = −J_p⁻¹ J_i q̇_i) for a step of the independent coordinates, so Newton
        starts O(step²) from the solution (a closed pose's Jacobian is memoised by
        :meth:`_newton`; without it q is left as it is)."""
        jm = self._j_memo
        if jm is None or jm[0] != q.tobytes() or not np.any(step):
            return
        J = jm[1]
        try:
            dq = -np.linalg.solve(J[:, self.passive], J[:, self.independent] @ step)
        except np.linalg.LinAlgError:
            return
        if np.all(np.isfinite(dq)) and np.max(np.abs(dq)) < 0.5:
            q[np.array(self.passive)] += dq

    # ------------------------------------------------------------------ velocity level
    def reduction(self, q: np.ndarray) -> np.ndarray:
        """The map S (nv, 2) with q̇ = S [φ̇_BM, φ̇_4] (constraint Jacobian null space).

        Sᵀ reduces generalized forces of the tree to torques at J1 and J2 (virtual work).
        """
        key = q.tobytes()
        if self._s_memo is not None and self._s_memo[0] == key:
            return self._s_memo[1].copy()
        jm = self._j_memo
        J = jm[1] if jm is not None and jm[0] == key else self.constraint_jacobian(q)
        Ji, Jp = J[:, self.independent], J[:, self.passive]
        S = np.zeros((self.model.nv, 2))
        S[self.independent, :] = np.eye(2)
        S[self.passive, :] = -np.linalg.solve(Jp, Ji)
        self._s_memo = (key, S.copy())
        return S

    def motion(self, q: np.ndarray, qd_ind, qdd_ind) -> tuple[np.ndarray, np.ndarray]:
        """Velocities and accelerations of every joint from those of J1 and J2.

        q̈_p = −J_p⁻¹ (J_i q̈_i + J̇ q̇), where J̇ q̇ (the velocity-product term) is the in-plane
        relative classical acceleration of the closure frames at q̈ = 0.

        Returns
        -------
        v, a : ndarray (nv,)
        """
        qd_ind = np.asarray(qd_ind, dtype=float)
        qdd_ind = np.asarray(qdd_ind, dtype=float)
        J = self.constraint_jacobian(q)
        Ji, Jp = J[:, self.independent], J[:, self.passive]
        v = np.zeros(self.model.nv)
        v[self.independent] = qd_ind
        v[self.passive] = -np.linalg.solve(Jp, Ji @ qd_ind)
        gamma = self.velocity_product(q, v)
        a = np.zeros(self.model.nv)
        a[self.independent] = qdd_ind
        a[self.passive] = -np.linalg.solve(Jp, Ji @ qdd_ind + gamma)
        return v, a

    def velocity_product(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """J̇(q, q̇) q̇ of the closure constraints (2m,) [m/s²]."""
        m, d = self.model, self.data
        pin.forwardKinematics(m, d, q, v, np.zeros(m.nv))
        pin.updateFramePlacements(m, d)
        out = []
        for a, b in zip(self._fa, self._fb, strict=True):
            aa = pin.getFrameClassicalAcceleration(m, d, a, _LWA).linear
            ab = pin.getFrameClassicalAcceleration(m, d, b, _LWA).linear
            out.append(self._E @ (aa - ab))
        return np.concatenate(out)

    # ------------------------------------------------------------------ forces
    def joint_torques(self, q: np.ndarray, v: np.ndarray | None = None, a: np.ndarray | None = None,
                      base_specific_force=(0.0, 0.0, GRAVITY), base_omega=(0.0, 0.0, 0.0),
                      base_domega=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Generalized forces of the tree (nv,) needed for a motion, by RNEA on the free-flyer model.

        Gravity enters through the specific force of the chassis origin ("gravity points upwards",
        thesis 2.6.6): the model's gravity is zero, the base's linear velocity zero and its
        linear acceleration the specific force, so spatial and classical accelerations coincide.

        Parameters
        ----------
        q, v, a : ndarray (nv,)
            Loader joint positions, velocities, accelerations (default v = a = 0).
        base_specific_force : array (3,)
            Specific force f = a − g of the chassis origin (K2 origin, on the J1 axis) in K2
            [m/s²]; at rest on level ground (0, 0, +g).
        base_omega, base_domega : array (3,)
            Chassis angular velocity [rad/s] and acceleration [rad/s²] in K2.
        """
        nv = self.model.nv
        v = np.zeros(nv) if v is None else v
        a = np.zeros(nv) if a is None else a
        qf = np.concatenate([[0, 0, 0, 0, 0, 0, 1.0], q])
        vf = np.concatenate([[0, 0, 0], base_omega, v])
        af = np.concatenate([base_specific_force, base_domega, a])
        self.model_ff.gravity.setZero()
        tau = pin.rnea(self.model_ff, self.data_ff, qf, vf, af)
        return np.array(tau[6:])

    def reduce(self, q: np.ndarray, tau: np.ndarray) -> tuple[float, float]:
        """(TQ1, TQ2) = Sᵀ τ: generalized forces of the tree reduced to J1 and J2 [N m]."""
        t = self.reduction(q).T @ tau
        return float(t[0]), float(t[1])

    def cylinder_tau(self, forces: dict[str, float]) -> np.ndarray:
        """Generalized forces (nv,) of cylinder forces; a function's force is shared equally
        by its cylinders (both cylinders of a function see the same pressures) [N]."""
        tau = np.zeros(self.model.nv)
        for fn, force in forces.items():
            cyls = self.spec.cylinders_of(fn)
            if not cyls:
                raise KeyError(f"machine {self.spec.name!r} has no hydraulic function {fn!r}")
            for c in cyls:
                tau[self._cyl_v[c.name]] += force / len(cyls)
        return tau

    def cylinder_torques(self, q: np.ndarray, forces: dict[str, float]) -> tuple[float, float]:
        """Torques at J1 and J2 from cylinder forces by virtual work (the static model's
        TQ_meas, thesis 4.1.3 generalised) [N m]."""
        return self.reduce(q, self.cylinder_tau(forces))

    def function_levers(self, q: np.ndarray) -> np.ndarray:
        """(2, n_functions): ∂stroke/∂(φ_BM, φ_4) per function, i.e. TQ per newton of cylinder force."""
        S = self.reduction(q)
        return np.column_stack(
            [np.mean([S[self._cyl_v[c.name]] for c in self.spec.cylinders_of(f)], axis=0) for f in self.functions]
        )

    def point_mass_tau(self, q: np.ndarray, mass: float, point_k4, specific_force_k2) -> np.ndarray:
        """Generalized forces (nv,) needed to hold a point mass on the tool carrier under a uniform
        specific force (e.g. f = −g) [N m]: τ = J_pᵀ m f (static)."""
        pin.computeJointJacobians(self.model, self.data, q)
        Jp = self._point_jacobian(self._jid[self.spec.j2], point_k4)
        return Jp.T @ (mass * np.asarray(specific_force_k2, dtype=float))

    def _point_jacobian(self, jid: int, point_local) -> np.ndarray:
        """(3, nv) linear Jacobian, world axes, of a point fixed in joint ``jid``'s frame
        (after ``computeJointJacobians``): v_p = v_o + ω × r."""
        d = self.data
        r = d.oMi[jid].rotation @ np.asarray(point_local, dtype=float)
        J = pin.getJointJacobian(self.model, d, jid, _LWA)
        return J[:3] - pin.skew(r) @ J[3:]

    def oil_torques(self, q: np.ndarray, specific_force_k2=(0.0, 0.0, GRAVITY)) -> tuple[float, float]:
        """(TQ1, TQ2) that the cylinders' oil needs per unit of its density [N m per kg/m³].

        The oil of a cylinder fills its chambers, V = A_A (s − s_min) + A_B (s_max − s) at the
        pin-to-pin length s (dead volumes unknown, left out), and moves with the barrel (thesis
        4.5.2.2: a model whose parts were weighed drained lacks it). Placed at the barrel's
        centre of gravity (the body that carries the cylinder's prismatic joint; its pivot when
        the machine description gives it no mass) and held against a uniform specific force f
        of the chassis (K2; (0, 0, g) at rest on level ground): τ = Σ J_cogᵀ V f, reduced to
        J1 and J2 by Sᵀ like every other generalized force.
        """
        m = self.model
        S = self.reduction(q)
        pin.computeJointJacobians(m, self.data, q)
        f = np.asarray(specific_force_k2, dtype=float)
        tau = np.zeros(m.nv)
        for c in self.spec.cylinders:
            s = min(max(float(q[self._vidx[c.joint]]), c.stroke_min), c.stroke_max)   # at the stops
            vol = c.area_a * (s - c.stroke_min) + c.area_b * (c.stroke_max - s)
            jb = m.parents[self._jid[c.joint]]
            if jb == 0:         # a barrel fixed to the chassis: its oil loads neither joint
                continue
            tau += self._point_jacobian(jb, m.inertias[jb].lever).T @ (vol * f)
        t = S.T @ tau
        return float(t[0]), float(t[1])

    def oil_torques_batch(self, phi_bm, phi_4, specific_force_k2=None) -> np.ndarray:
        """:meth:`oil_torques` sample by sample (n, 2); NaN where the chain does not assemble
        or an angle is missing. ``specific_force_k2`` (n, 3), default (0, 0, g)."""
        pb, p4 = np.asarray(phi_bm, dtype=float), np.asarray(phi_4, dtype=float)
        n = pb.shape[0]
        f = (np.tile([0.0, 0.0, GRAVITY], (n, 1)) if specific_force_k2 is None
             else np.asarray(specific_force_k2, dtype=float).reshape(n, 3))
        out = np.full((n, 2), np.nan)
        for i in range(n):
            if not (np.isfinite(pb[i]) and np.isfinite(p4[i]) and np.all(np.isfinite(f[i]))):
                continue
            try:
                q = self.solve(float(pb[i]), float(p4[i]), check_limits=False)
            except UnreachablePoseError:
                continue
            out[i] = self.oil_torques(q, f[i])
        return out

    def static_equilibrium(self, phi_bm: float, phi_4: float, payload_mass: float = 0.0,
                           payload_cog_k4=(0.0, 0.0, 0.0), gravity_k2=(0.0, 0.0, -GRAVITY)) -> dict[str, float]:
        """Cylinder forces per function (both cylinders summed) that hold the loader still [N].

        Parameters
        ----------
        phi_bm, phi_4 : float
            Pose [rad].
        payload_mass : float
            Payload rigidly on the tool carrier [kg].
        payload_cog_k4 : array (3,)
            Its CoG in K4 [m].
        gravity_k2 : array (3,)
            Gravity in the chassis frame K2 [m/s²] (a tilted machine has x/y components).
        """
        if len(self.functions) != 2:
            raise ValueError("static_equilibrium needs exactly two hydraulic functions")
        q = self.solve(phi_bm, phi_4)
        f = -np.asarray(gravity_k2, dtype=float)
        tau = self.joint_torques(q, base_specific_force=f)
        if payload_mass:
            tau = tau + self.point_mass_tau(q, payload_mass, payload_cog_k4, f)
        S = self.reduction(q)
        need = S.T @ tau
        lev = np.column_stack([S.T @ self.cylinder_tau({fn: 1.0}) for fn in self.functions])
        forces = np.linalg.solve(lev, need)
        return {fn: float(x) for fn, x in zip(self.functions, forces, strict=True)}

    # ------------------------------------------------------------------ strokes and angles
    def strokes(self, phi_bm: float, phi_4: float, q: np.ndarray | None = None) -> dict[str, float]:
        """Cylinder stroke (pin-to-pin length) per function for a pose [m] (thesis 3.8)."""
        q = self.solve(phi_bm, phi_4, check_limits=False) if q is None else q
        return {f: float(np.mean([q[self._cyl_v[c.name]] for c in self.spec.cylinders_of(f)])) for f in self.functions}

    def stroke_velocities(self, q: np.ndarray, qd_ind) -> dict[str, float]:
        """Stroke velocity per function [m/s] from (φ̇_BM, φ̇_4) (positive = extending)."""
        lev = self.function_levers(q)
        vel = lev.T @ np.asarray(qd_ind, dtype=float)
        return {f: float(x) for f, x in zip(self.functions, vel, strict=True)}

    def angles_from_strokes(self, stroke_boom: float, stroke_bucket: float, tol: float = 1e-12) -> tuple[float, float]:
        """Invert :meth:`strokes`: (φ_BM, φ_4) for the two function strokes [rad].

        Raises
        ------
        UnreachablePoseError
            A stroke outside its cylinder's range, or no pose reaches the pair.
        """
        fns = self.functions
        target = np.array([stroke_boom, stroke_bucket], dtype=float)
        for f, s in zip(fns, target, strict=True):
            c = self.spec.cylinders_of(f)[0]
            if not (np.isfinite(s) and c.stroke_min - 1e-9 <= s <= c.stroke_max + 1e-9):
                raise UnreachablePoseError(
                    f"stroke {s:.6g} m of function {f!r} is outside [{c.stroke_min}, {c.stroke_max}] m"
                )
        q = self._q_last.copy()
        x = q[self.independent].copy()
        for _ in range(60):
            q = self.solve(x[0], x[1], q_guess=q, check_limits=False)
            cur = np.array([self.strokes(0, 0, q=q)[f] for f in fns])
            err = cur - target
            if np.max(np.abs(err)) < tol:
                return float(x[0]), float(x[1])
            lev = self.function_levers(q).T  # d stroke / d (phi_bm, phi_4)
            dx = np.linalg.solve(lev, -err)
            if np.max(np.abs(dx)) > 0.2:
                dx *= 0.2 / np.max(np.abs(dx))
            x = x + dx
        if np.max(np.abs(err)) < 1e-9:
            return float(x[0]), float(x[1])
        raise UnreachablePoseError(f"no pose reaches strokes {target} (residual {np.max(np.abs(err)):.3g} m)")

    # ------------------------------------------------------------------ frames
    def frame_placement(self, q: np.ndarray, frame: str) -> pin.SE3:
        """Placement of a URDF link/frame in K2 at configuration q."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.model.getFrameId(frame)]

    def frame_in_parent(self, frame: str) -> tuple[str, pin.SE3]:
        """(parent joint name, placement of the frame in that joint's frame); "universe" = K2."""
        f = self.model.frames[self.model.getFrameId(frame)]
        return self.model.names[f.parentJoint], f.placement

    @property
    def j2_position_k3(self) -> np.ndarray:
        """r_N: J2 in K3 (the boom frame) [m]."""
        return np.array(self.model.jointPlacements[self._jid[self.spec.j2]].translation)

    @property
    def payload_point_k4(self) -> np.ndarray:
        """The assumed payload point r_cogL in K4 (4.2.2.1) [m]."""
        return np.array(self.model.frames[self._payload_fid].placement.translation)

    # ------------------------------------------------------------------ reduced model (4.6.1)
    def reduced_model(self, phi_bm: float, phi_4: float) -> ReducedModel:
        """m_Sum, r_cogSum (K3) and Θ_Sum of the reduced multi-body model at a pose (eqs. 4.47–4.50).

        r_cogSum is exact for static loads: [TQ1 − TQ2]_y of all parts under a uniform specific
        force f equals [m_Sum r_cogSum × f]_y; evaluated for f along x and z of K3. Θ_Sum is the
        box estimate of eq. 4.47 with the boom length |r_N| and the box height of the machine
        description (A.13), m_BU being the mass of J2's own body.
        """
        q = self.solve(phi_bm, phi_4, check_limits=False)
        S = self.reduction(q)  # also leaves the forward kinematics of q in self.data
        R = self.data.oMi[self._jid[self.spec.j1]].rotation  # K3 -> K2
        d = []
        for e in (np.array([1.0, 0, 0]), np.array([0, 0, 1.0])):
            t = S.T @ self.joint_torques(q, base_specific_force=R @ e)
            d.append(t[0] - t[1])
        r = np.array([-d[1] / self.m_sum, 0.0, d[0] / self.m_sum])
        # a point mass m at r in K3: [r × m x̂]_y = m r_z, [r × m ẑ]_y = −m r_x
        n = float(np.linalg.norm(self.j2_position_k3))
        theta = (self.m_sum - self._j2_child_mass) * (n**2 + self.spec.box_height**2) / 12.0
        return ReducedModel(self.m_sum, r, theta)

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

from contextlib import contextmanager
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
        self._kin: tuple[list, list, list] | None = None  # joint constants of the batched kinematics
        self._plan: dict | None = None  # constants of the planar closure kernel
        self._table: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # warm starts of solve_batch
        self._data_batch = None  # private Pinocchio data of the batch methods' per-sample solves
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

    # ------------------------------------------------------------------ vectorized closed-chain solve
    _TABLE_STEP = 0.1
    """Largest spacing of the warm-start table's (φ_BM, φ_4) grid [rad]."""
    _TABLE_MARGIN = 0.1
    """How far the warm-start table reaches beyond the J1/J2 limits [rad]."""
    _CHUNK = 8192
    """Samples per pass of the batched kinematics (bounds its memory to ≈ 30 MB)."""
    _BRANCH_JUMP = 0.2
    """A batched Newton that moves a passive joint further than this from its warm start [rad or
    m] is not trusted to have stayed on the branch; the sample is solved by :meth:`solve`."""

    @contextmanager
    def _isolated(self):
        """Run per-sample solves on private Pinocchio data and restore the per-sample state
        (``_q_last`` and the memos) afterwards, so the batch methods change no later result."""
        if self._data_batch is None:
            self._data_batch = self.model.createData()
        saved = (self.data, self._q_last, self._memo, self._s_memo, self._j_memo)
        self.data = self._data_batch
        try:
            yield
        finally:
            self.data, self._q_last, self._memo, self._s_memo, self._j_memo = saved

    def _kinematics(self) -> tuple[list[tuple], list[tuple], list[tuple]]:
        """Constants of the batched kinematics (:meth:`_planar`), made once.

        Per joint i ≥ 1 of the tree: (parent, R_pl, t_pl, R_pl a, revolute), its placement in
        its parent ``jointPlacements[i]`` (R_pl, t_pl) and its local unit axis a (rotation or
        translation), from the LOCAL joint Jacobian column (the joint's motion subspace,
        constant for a 1-dof joint). Per closure frame: (residual rows, sign, parent joint,
        placement translation, supporting joints). Blocks: the passive constraint Jacobian J_p is block diagonal after a permutation (rows
        of a closure depend only on the joints supporting its frames; e.g. the left and right
        linkages are independent); (rows (g, k), passive positions (g, k)) per block size k
        with the g blocks of that size, or one block of all rows when the structure is not
        square.
        """
        if self._kin is not None:
            return self._kin
        m = self.model
        d = m.createData()
        pin.computeJointJacobians(m, d, pin.neutral(m))
        kin = []
        for i in range(1, m.njoints):
            col = pin.getJointJacobian(m, d, i, pin.ReferenceFrame.LOCAL)[:, m.joints[i].idx_v]
            revolute = bool(np.linalg.norm(col[3:]) > 1e-12)
            a = np.array(col[3:] if revolute else col[:3])
            a /= np.linalg.norm(a)
            pl = m.jointPlacements[i]
            R_pl = np.array(pl.rotation)
            kin.append((m.parents[i], R_pl, np.array(pl.translation), R_pl @ a, revolute))
        frames = []
        nrows = 2 * len(self._fa)
        pattern = np.zeros((nrows, m.nv), dtype=bool)
        for c, pair in enumerate(zip(self._fa, self._fb, strict=True)):
            for sign, fid in zip((1.0, -1.0), pair, strict=True):
                fr = m.frames[fid]
                j = fr.parentJoint
                anc = [int(k) for k in list(m.supports[j])[1:]]
                vcols = np.array([m.joints[k].idx_v for k in anc], dtype=int)
                frames.append((slice(2 * c, 2 * c + 2), sign, j, np.array(fr.placement.translation),
                               np.array(anc, dtype=int)))
                pattern[2 * c:2 * c + 2, vcols] = True
        # connected components of the rows/passive-columns graph of J_p's structure
        pat = pattern[:, self.passive]
        comp = -np.ones(nrows, dtype=int)
        for r0 in range(nrows):
            if comp[r0] >= 0:
                continue
            comp[r0], todo = r0, [r0]
            while todo:
                r = todo.pop()
                for r2 in np.flatnonzero(pat[:, pat[r]].any(axis=1)):
                    if comp[r2] < 0:
                        comp[r2] = r0
                        todo.append(r2)
        blocks: dict[int, list] = {}
        square = True
        for c0 in np.unique(comp):
            rows = np.flatnonzero(comp == c0)
            cols = np.flatnonzero(pat[rows].any(axis=0))
            square &= rows.size == cols.size
            blocks.setdefault(rows.size, []).append((rows, cols))
        if square:
            groups = [(np.array([b[0] for b in bl]), np.array([b[1] for b in bl])) for bl in blocks.values()]
        else:
            groups = [(np.arange(nrows)[None], np.arange(len(self.passive))[None])]
        self._kin = (kin, frames, groups)
        return self._kin

    def _planar(self):
        """Constants of the planar closure kernel (:meth:`_closure_planar`), made once.

        The mechanism is planar (checked in the constructor): every revolute axis is ±``axis``
        in K2 at every configuration, so body i's rotation is R_i(q) = R_axis(φ_i) R_i(0) with
        φ_i = Σ s_k q_k over the revolute joints k on its path (s_k = ±1: the joint's K2 axis is
        s_k ``axis``), and a vector c fixed in body i has the in-plane coordinates
        ζ(R_i c) = e^{−iφ_i} ζ(R_i(0) c), ζ(v) = E₀·v + i E₁·v (``self._E``). A closure frame's
        position o_j + R_j t_f is the sum over the joints k on its path of R_λ(k) t_pl,k (plus
        R_λ(k) R_pl,k a_k s_k for a prismatic joint of stroke s_k), so the in-plane closure
        residual ζ_c = Σ_b W[b, c] x_b e^{−iφ_b} is a sum over "phasors" b = (body, prismatic
        joint or none) with complex constants W and x_b = s_k or 1, and its derivative is
        ∂ζ_c/∂q_j = Σ_b W[b, c] (−i A[b, j] x_b + [j = k_b]) e^{−iφ_b}.

        Returns a dict: ``A`` (n_b, nq) with φ_b = A q, ``pq`` (n_p,) the prismatic phasors,
        ``pj`` (n_p,) their joints' q indices, ``M`` (2 (n_b + n_p), 2m (1 + nq)) with
        [residual | Jacobian] = [x cos φ, cos φ_p, x sin φ, sin φ_p] M (rows 2c, 2c + 1 of
        closure c: E₀, E₁); ``newton`` and ``levers``, the columns of M that Newton and the
        levers need, J_p's blocks of :meth:`_kinematics` padded to one size ``k`` (``nb``
        blocks; ``pad``, ``valid``, ``pos`` place the padding and the passive joints).
        """
        if self._plan is not None:
            return self._plan
        m = self.model
        kin, frames, groups = self._kinematics()
        nq, nc = m.nq, len(self._fa)
        R0 = [np.eye(3)]
        A = [np.zeros(nq)]
        for i, (par, R_pl, _t, a_pl, revolute) in enumerate(kin, start=1):
            R0.append(R0[par] @ R_pl)
            row = A[par].copy()
            if revolute:
                s = float(np.sign((R0[par] @ a_pl) @ self.axis))
                row[m.joints[i].idx_q] += s
            A.append(row)
        E = self._E

        def zeta(v):
            w = E @ v
            return complex(w[0], w[1])

        keys: dict[tuple[int, int], int] = {}
        W: list[np.ndarray] = []

        def add(body, prism, c, value):
            b = keys.setdefault((body, prism), len(keys))
            if b == len(W):
                W.append(np.zeros(nc, dtype=complex))
            W[b][c] += value

        for rows, sign, j, t_f, anc in frames:
            c = rows.start // 2
            for k in anc.tolist():
                par, _R, t_pl, a_pl, revolute = kin[k - 1]
                add(par, -1, c, sign * zeta(R0[par] @ t_pl))
                if not revolute:
                    add(par, m.joints[k].idx_q, c, sign * zeta(R0[par] @ a_pl))
            add(j, -1, c, sign * zeta(R0[j] @ t_f))
        kl = list(keys)
        Ab = np.array([A[body] for body, _ in kl])
        W = np.array(W)
        pq = np.array([b for b, (_, p) in enumerate(kl) if p >= 0], dtype=int)
        pj = np.array([kl[b][1] for b in pq], dtype=int)
        Ma = -1j * W[:, :, None] * Ab[:, None, :]  # (n_b, n_c, nq): ∂/∂q of the phasors' angles
        Mp = np.zeros((pq.size, nc, nq), dtype=complex)  # ∂/∂s of the prismatic phasors
        for r, (b, jq) in enumerate(zip(pq, pj, strict=True)):
            Mp[r, :, jq] = W[b]
        # real form: with T = x (cos φ − i sin φ) and a complex row z M, Re = x cos·Re M + x sin·Im M,
        # Im = x cos·Im M − x sin·Re M; columns [residual (n_c, 2) | Jacobian (n_c, 2, nq)]
        K = len(kl) + pq.size
        Mc = np.zeros((K, nc, 1 + nq), dtype=complex)
        Mc[:len(kl), :, 0] = W
        Mc[:, :, 1:] = np.concatenate([Ma, Mp])
        Mr = np.zeros((2, K, nc, 2, 1 + nq))
        Mr[0, :, :, 0], Mr[0, :, :, 1] = Mc.real, Mc.imag
        Mr[1, :, :, 0], Mr[1, :, :, 1] = Mc.imag, -Mc.real
        Mres = Mr[..., 0].reshape(2 * K, 2 * nc)
        Mjac = Mr[..., 1:].reshape(2 * K, 2 * nc * nq)
        M = np.hstack([Mres, Mjac])  # [residual | Jacobian (row-major (2m, nv); nq == nv)]
        # the rows Newton and the levers need (samples last): J_p's blocks, each padded to the
        # largest with the identity, so that one stacked solve takes them all; the residual and
        # J_i's rows in the same order (slot i of block b: row (i, b))
        nr, pas, ind = 2 * nc, np.array(self.passive), np.array(self.independent)
        blocks = [(rw, cl) for rows, cols in groups for rw, cl in zip(rows, cols, strict=True)]
        nb, kmax = len(blocks), max(rw.size for rw, _ in blocks)
        zero = M.shape[1]  # a zero column
        res = np.full((kmax, nb), zero)
        jac = np.full((kmax, kmax, nb), zero)
        lev = np.full((kmax, 2, nb), zero)
        pos = np.full((kmax, nb), -1)
        for b, (rw, cl) in enumerate(blocks):
            k = rw.size
            res[:k, b] = rw
            jac[:k, :k, b] = nr + rw[:, None] * nq + pas[cl][None, :]
            lev[:k, :, b] = nr + rw[:, None] * nq + ind[None, :]
            pos[:k, b] = cl
        Mz = np.hstack([M, np.zeros((M.shape[0], 1))]).T
        self._plan = {
            "A": Ab, "pq": pq, "pj": pj, "M": M,
            "newton": np.ascontiguousarray(Mz[np.concatenate([res.ravel(), jac.ravel()])]),
            "levers": np.ascontiguousarray(Mz[lev.ravel()]),
            "nb": nb, "k": kmax, "pad": [np.flatnonzero(pos[i] < 0) for i in range(kmax)],
            "valid": np.flatnonzero(pos.ravel() >= 0), "pos": pos.ravel()[pos.ravel() >= 0],
        }
        return self._plan

    def _phasors(self, qt: np.ndarray) -> np.ndarray:
        """[x cos φ, cos φ_p, x sin φ, sin φ_p] (2 (n_b + n_p), n) of :meth:`_planar` at the
        configurations qt (nq, n), samples last."""
        pl = self._planar()
        pq = pl["pq"]
        phi = pl["A"] @ qt
        c, s = np.cos(phi), np.sin(phi)
        cp, sp = c[pq], s[pq]
        x = qt[pl["pj"]]
        c[pq] *= x
        s[pq] *= x
        return np.concatenate([c, cp, s, sp])

    def _closure_planar(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closure residual (n, 2m) [m] and constraint Jacobian (n, 2m, nv) at n configurations
        q (n, nq), samples first: the vectorized :meth:`closure_residual` and
        :meth:`constraint_jacobian` (:meth:`_planar`)."""
        out = self._phasors(q.T).T @ self._planar()["M"]
        nr = 2 * len(self._fa)
        return out[:, :nr], out[:, nr:].reshape(q.shape[0], nr, self.model.nv)

    def _solve_blocks(self, out: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """X (n_passive, c, n) with J_p X = B, all blocks of J_p (:meth:`_planar`) in one stacked
        solve, from out = plan["newton"] @ y (J_p's padded blocks after the residual; changed)
        and B's padded rows b (k, c, n_blocks n; changed); ok (n,) False (X NaN) where J_p is
        singular."""
        pl = self._planar()
        nb, k = pl["nb"], pl["k"]
        n = out.shape[1]
        a = out[nb * k:].reshape(k, k, nb, n)
        for i, pad in enumerate(pl["pad"]):  # the padding's identity
            if pad.size:
                a[i, i, pad] = 1.0
        c = b.shape[1]
        x = self._solve_stack(a.reshape(k, k, nb * n).transpose(2, 0, 1), b.transpose(2, 0, 1))[0]
        x = x.transpose(1, 2, 0)  # (k, c, nb n)
        X = np.empty((len(self.passive), c, n))
        X[pl["pos"]] = x.reshape(k, c, nb, n).transpose(0, 2, 1, 3).reshape(k * nb, c, n)[pl["valid"]]
        ok = np.all(np.isfinite(X), axis=(0, 1))
        X[:, :, ~ok] = np.nan
        return X, ok

    def _levers_rows(self, y: np.ndarray, out: np.ndarray) -> np.ndarray:
        """S_p = −J_p⁻¹ J_i (n, n_passive, 2) from the phasors y and out = plan["newton"] @ y
        (NaN where J_p is singular)."""
        pl = self._planar()
        b = -(pl["levers"] @ y).reshape(pl["k"], 2, -1)
        return self._solve_blocks(out, b)[0].transpose(2, 0, 1)

    @staticmethod
    def _solve_stack(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x with A x = b for stacks A (n, k, k), b (n, k, c); ok (n,) False (x NaN) where A is
        singular or x not finite."""
        try:
            x = np.linalg.solve(A, b)
        except np.linalg.LinAlgError:  # one singular matrix fails the whole stack
            x = np.full(b.shape, np.nan)
            for i in range(A.shape[0]):
                try:
                    x[i] = np.linalg.solve(A[i], b[i])
                except np.linalg.LinAlgError:
                    pass
        ok = np.all(np.isfinite(x), axis=(1, 2))
        x[~ok] = np.nan
        return x, ok

    def _newton_batch(self, q: np.ndarray, max_iter: int = 20, tol: float = 1e-12,
                      levers: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """Newton on the passive joints of every row of q (n, nq), in place, like :meth:`_newton`
        (same step cap: max |Δq| 0.5); a row leaves the iteration when max |r| < ``tol``.
        Returns (n,) bool: converged, and with ``levers`` S_p = −J_p⁻¹ J_i (n, n_passive, 2) at
        the converged rows from the Jacobian of their final check (NaN elsewhere)."""
        pas = np.array(self.passive)
        pl = self._planar()
        k, nr = pl["k"], pl["nb"] * pl["k"]  # padded residual rows
        conv = np.zeros(q.shape[0], dtype=bool)
        sp = np.full((q.shape[0], pas.size, 2), np.nan) if levers else None
        act = np.flatnonzero(np.all(np.isfinite(q), axis=1))
        qt = q[act].T.copy()  # (nq, n_active), samples last
        for it in range(max_iter + 1):
            if act.size == 0:
                break
            y = self._phasors(qt)
            out = pl["newton"] @ y
            r = out[:nr]
            done = np.max(np.abs(r), axis=0) < tol  # NaN: not done
            if done.any():
                conv[act[done]] = True
                if levers:
                    sp[act[done]] = (self._levers_rows(y, out) if done.all()
                                     else self._levers_rows(y[:, done], out[:, done]))
            keep = ~done
            if it == max_iter or not keep.any():
                break
            if not keep.all():
                q[act[done]] = qt[:, done].T
                out, r, qt, act = out[:, keep], r[:, keep], qt[:, keep], act[keep]
            dq, good = self._solve_blocks(out, -r.reshape(k, 1, -1))
            if not good.all():
                q[act[~good]] = qt[:, ~good].T
                act, dq, qt = act[good], dq[..., good], qt[:, good]
            dq = dq[:, 0]
            big = np.max(np.abs(dq), axis=0, initial=0.0)
            qt[pas] += np.where(big > 0.5, 0.5 / np.maximum(big, 1e-300), 1.0) * dq
        if act.size:
            q[act] = qt.T
        return conv, sp

    def _warm_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(φ_BM grid, φ_4 grid, configurations (n_a, n_b, nq)) of the warm-start table, NaN
        where the linkage does not assemble.

        Built once, on first use, with the per-sample continuation (:meth:`_walk`) from the
        reference pose: along the φ_BM line through the reference pose, then from each of its
        nodes along φ_4, every node continued from its neighbour, so every entry lies on the
        branch of the assembly hints. A line stops at its first node that does not assemble.
        Spacing ≤ ``_TABLE_STEP`` over the J1/J2 limits widened by ``_TABLE_MARGIN``.
        """
        if self._table is not None:
            return self._table
        grids = []
        for name in (self.spec.j1, self.spec.j2):
            lo, hi = self.limits[name]
            lo, hi = lo - self._TABLE_MARGIN, hi + self._TABLE_MARGIN
            grids.append(np.linspace(lo, hi, int(np.ceil((hi - lo) / self._TABLE_STEP)) + 1))
        ga, gb = grids
        table = np.full((ga.size, gb.size, self.model.nq), np.nan)
        i1, i2 = self.independent

        def line(q0, nodes):  # continue from q0 through nodes [(i, j), ...] until one fails
            q = q0
            for i, j in nodes:
                try:
                    q = self._walk(q.copy(), ga[i], gb[j], max_step=self._TABLE_STEP)
                except UnreachablePoseError:
                    return
                table[i, j] = q

        with self._isolated():
            a0 = int(np.argmin(np.abs(ga - self._q_ref[i1])))
            b0 = int(np.argmin(np.abs(gb - self._q_ref[i2])))
            line(self._q_ref.copy(), [(a0, b0)])
            if np.all(np.isfinite(table[a0, b0])):
                line(table[a0, b0], [(i, b0) for i in range(a0 + 1, ga.size)])
                line(table[a0, b0], [(i, b0) for i in range(a0 - 1, -1, -1)])
            for i in range(ga.size):
                if np.all(np.isfinite(table[i, b0])):
                    line(table[i, b0], [(i, j) for j in range(b0 + 1, gb.size)])
                    line(table[i, b0], [(i, j) for j in range(b0 - 1, -1, -1)])
        table[..., i1] = ga[:, None]
        table[..., i2] = gb[None, :]
        table[~np.all(np.isfinite(table), axis=2)] = np.nan
        self._table = (ga, gb, table)
        return self._table

    def _warm_starts(self, pb: np.ndarray, p4: np.ndarray) -> np.ndarray:
        """Warm starts (n, nq) from the table: bilinear in the cell of (φ_BM, φ_4) when its four
        corners assemble, else the assembling corner of largest bilinear weight (the nearest);
        NaN outside the table or without such a corner."""
        ga, gb, table = self._warm_table()
        n = pb.size
        out = np.full((n, self.model.nq), np.nan)
        u = (pb - ga[0]) / (ga[1] - ga[0])
        w = (p4 - gb[0]) / (gb[1] - gb[0])
        inside = (u >= 0) & (u <= ga.size - 1) & (w >= 0) & (w <= gb.size - 1)  # NaN: outside
        idx = np.flatnonzero(inside)
        if idx.size == 0:
            return out
        u, w = u[idx], w[idx]
        i = np.minimum(np.floor(u).astype(int), ga.size - 2)
        j = np.minimum(np.floor(w).astype(int), gb.size - 2)
        tu, tw = (u - i)[:, None], (w - j)[:, None]
        c = [table[i, j], table[i + 1, j], table[i, j + 1], table[i + 1, j + 1]]
        weights = [(1 - tu) * (1 - tw), tu * (1 - tw), (1 - tu) * tw, tu * tw]
        q = sum(wk * ck for wk, ck in zip(weights, c, strict=True))
        full = np.all(np.isfinite(q), axis=1)
        if full.all():
            out[idx] = q
            return out
        wgt = np.column_stack([np.where(np.isfinite(ck[:, 0]), wk[:, 0], -1.0)
                               for wk, ck in zip(weights, c, strict=True)])
        near = np.argmax(wgt, axis=1)  # the assembling corner of largest weight (NaN if none)
        q_near = np.stack(c, axis=1)[np.arange(idx.size), near]
        out[idx] = np.where(full[:, None], q, q_near)
        return out

    def solve_batch(self, phi_bm, phi_4, max_iter: int = 20) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`solve` (without the limit check) for n poses at once, vectorized.

        Every row starts from the warm-start table (a grid of solutions over the J1/J2 limits
        plus a margin, made once per model by the per-sample continuation from the reference
        pose; interpolated bilinearly in the pose's grid cell), and a batched Newton iteration on
        the passive joints (forward kinematics and constraint Jacobian in NumPy, one stacked
        linear solve per iteration) closes all closures to 1e-12 m. A row therefore lies on the
        same branch of every closed chain as :meth:`solve` and agrees with it to the accuracy
        of the closure solve (≈1e-12; ≈1e-10 near a dead point of a linkage). Rows whose Newton
        does not converge within ``max_iter`` iterations, that move further than
        ``_BRANCH_JUMP`` from their warm start, or that lie outside the table (more than
        ``_TABLE_MARGIN`` beyond the J1/J2 limits) are solved by :meth:`solve` from the
        nearest table entry (≈1–20 ms each; a pose that does not assemble always takes this
        way). The per-sample state (last solution, memos, ``data``) is left as it was, so the
        per-sample methods give the same results before and after.

        Parameters
        ----------
        phi_bm, phi_4 : array_like (n,)
            Boom angle at J1 and tool-carrier angle at J2 [rad]; scalars broadcast.
        max_iter : int
            Batched Newton iterations before the per-sample fallback.

        Returns
        -------
        q : ndarray (n, nq)
            Full configurations (joint angles [rad], cylinder pin-to-pin lengths [m]); NaN rows
            where ``ok`` is False.
        ok : ndarray (n,) of bool
            False where an angle is not finite, lies more than 1 rad beyond its joint's limits
            (what ``solve(check_limits=False)`` refuses), or the linkage does not assemble. No
            exception is raised for such rows.

        Examples
        --------
        >>> lm = LoaderModel()
        >>> q, ok = lm.solve_batch([0.0, -0.3, np.nan], [0.3, 0.4, 0.0])
        >>> ok.tolist()
        [True, True, False]
        >>> bool(np.max(np.abs(q[0] - lm.solve(0.0, 0.3, check_limits=False))) < 1e-10)
        True
        """
        return self._solve_batch(phi_bm, phi_4, max_iter)[:2]

    def _solve_batch(self, phi_bm, phi_4, max_iter: int = 20,
                     levers: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """:meth:`solve_batch`, with ``levers`` also S_p = −J_p⁻¹ J_i (n, n_passive, 2) of every
        row (from the batched Newton's final check, or :meth:`_tangent_batch` for the rows of
        the per-sample fallback; NaN where not ok)."""
        pb, p4 = np.broadcast_arrays(np.asarray(phi_bm, dtype=float), np.asarray(phi_4, dtype=float))
        pb, p4 = pb.ravel(), p4.ravel()
        n, nq = pb.size, self.model.nq
        q = np.full((n, nq), np.nan)
        ok = np.zeros(n, dtype=bool)
        sp = np.full((n, len(self.passive), 2), np.nan) if levers else None
        valid = np.ones(n, dtype=bool)
        for name, val in ((self.spec.j1, pb), (self.spec.j2, p4)):
            lo, hi = self.limits[name]
            valid &= np.isfinite(val) & (val >= lo - 1.0) & (val <= hi + 1.0)
        idx = np.flatnonzero(valid)
        if idx.size == 0:
            return q, ok, sp
        i1, i2 = self.independent
        pas = np.array(self.passive)
        rest = []
        for c0 in range(0, idx.size, self._CHUNK):  # chunks bound the memory of the kinematics
            ic = idx[c0:c0 + self._CHUNK]
            start = self._warm_starts(pb[ic], p4[ic])
            start[:, i1], start[:, i2] = pb[ic], p4[ic]
            sol = start.copy()
            conv, sp_c = self._newton_batch(sol, max_iter=max_iter, levers=levers)
            conv &= np.max(np.abs(sol[:, pas] - start[:, pas]), axis=1, initial=0.0) <= self._BRANCH_JUMP
            q[ic[conv]] = sol[conv]
            ok[ic[conv]] = True
            if levers:
                sp[ic[conv]] = sp_c[conv]
            rest.extend(ic[~conv].tolist())
        rest = np.array(rest, dtype=int)
        if rest.size:
            ga, gb, table = self._warm_table()
            nodes = np.flatnonzero(np.all(np.isfinite(table), axis=2).ravel())
            flat = table.reshape(-1, nq)[nodes]
            with self._isolated():
                for k in rest:
                    guess = None
                    if nodes.size:
                        d = ((flat[:, i1] - pb[k]) / (ga[1] - ga[0])) ** 2 + ((flat[:, i2] - p4[k]) / (gb[1] - gb[0])) ** 2
                        guess = flat[int(np.argmin(d))]
                    try:
                        q[k] = self.solve(float(pb[k]), float(p4[k]), q_guess=guess, check_limits=False)
                        ok[k] = True
                    except (UnreachablePoseError, np.linalg.LinAlgError):
                        pass
            if levers:
                sp[rest] = self._tangent_batch(q[rest])
        return q, ok, sp

    def strokes_batch(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Cylinder stroke (pin-to-pin length) per function at n configurations [m] (thesis 3.8):
        the vectorized :meth:`strokes` with ``q`` given (a function's cylinders averaged).

        Parameters
        ----------
        q : ndarray (n, nq)
            Configurations, e.g. from :meth:`solve_batch`; NaN rows give NaN.

        Returns
        -------
        dict[str, ndarray (n,)]
        """
        q = np.asarray(q, dtype=float).reshape(-1, self.model.nq)
        return {f: np.mean(q[:, [self._cyl_v[c.name] for c in self.spec.cylinders_of(f)]], axis=1)
                for f in self.functions}

    def function_levers_batch(self, q: np.ndarray) -> np.ndarray:
        """∂stroke/∂(φ_BM, φ_4) per function at n configurations (thesis 3.8; TQ at J1/J2 per
        newton of cylinder force by virtual work) [m/rad]: the vectorized :meth:`function_levers`.

        The rows of S = −J_p⁻¹ J_i (the reduction of :meth:`reduction`) of a function's cylinder
        joints, averaged over its cylinders, with the constraint Jacobian of every configuration
        from the batched forward kinematics.

        Parameters
        ----------
        q : ndarray (n, nq)
            Configurations with the closures closed, e.g. from :meth:`solve_batch`.

        Returns
        -------
        ndarray (n, 2, n_functions)
            ``[:, 0, k]`` per rad of φ_BM, ``[:, 1, k]`` per rad of φ_4 for function
            ``functions[k]``; NaN rows where q has a NaN or the linkage is at a dead point.
        """
        return self._levers_of(self._tangent_batch(np.asarray(q, dtype=float).reshape(-1, self.model.nq)))

    def _tangent_batch(self, q: np.ndarray) -> np.ndarray:
        """S_p = −J_p⁻¹ J_i (n, n_passive, 2) at configurations q (n, nq) (:meth:`_planar`);
        NaN rows where q has a NaN or J_p is singular."""
        sp = np.full((q.shape[0], len(self.passive), 2), np.nan)
        idx = np.flatnonzero(np.all(np.isfinite(q), axis=1))
        m_newton = self._planar()["newton"]
        for c0 in range(0, idx.size, self._CHUNK):
            ic = idx[c0:c0 + self._CHUNK]
            y = self._phasors(q[ic].T)
            sp[ic] = self._levers_rows(y, m_newton @ y)
        return sp

    def _levers_of(self, sp: np.ndarray) -> np.ndarray:
        """Function levers (n, 2, n_functions) from S_p (n, n_passive, 2): a function's cylinder
        rows averaged."""
        pos = {v: k for k, v in enumerate(self.passive)}
        out = np.empty((sp.shape[0], 2, len(self.functions)))
        for k, f in enumerate(self.functions):
            out[:, :, k] = np.mean(sp[:, [pos[self._cyl_v[c.name]] for c in self.spec.cylinders_of(f)], :], axis=1)
        return out

    BATCH_MIN_POSES = 8
    """From this many poses on :meth:`kinematics_batch` solves them together (:meth:`solve_batch`,
    ≈ 1 ms fixed cost and ≈ 8 µs per pose on the reference loader), below it one by one, each
    warm-started from the last solution (≈ 0.2–0.4 ms per pose of a smooth motion)."""

    def kinematics_batch(self, phi_bm, phi_4) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
        """Strokes and levers of n poses (thesis 3.8), the way that is faster for n.

        Returns
        -------
        ok : ndarray (n,) of bool
            Where the chain assembles and its levers are finite.
        strokes : dict of str -> ndarray (n,)
            Pin-to-pin length per function [m] (:meth:`strokes_batch`), NaN where not ``ok``.
        levers : ndarray (n, 2, n_functions)
            :meth:`function_levers_batch` [m/rad], NaN where not ``ok``.
        """
        pb, p4 = np.broadcast_arrays(np.asarray(phi_bm, dtype=float), np.asarray(phi_4, dtype=float))
        pb, p4 = pb.ravel(), p4.ravel()
        n, nf = pb.size, len(self.functions)
        if n >= self.BATCH_MIN_POSES:
            q, ok, sp = self._solve_batch(pb, p4, levers=True)  # levers from Newton's last Jacobian
            strokes, levers = self.strokes_batch(q), self._levers_of(sp)
        else:
            ok = np.zeros(n, dtype=bool)
            strokes = {fn: np.full(n, np.nan) for fn in self.functions}
            levers = np.full((n, 2, nf), np.nan)
            for i in range(n):
                try:
                    q = self.solve(float(pb[i]), float(p4[i]), check_limits=False)
                    st = self.strokes(0.0, 0.0, q=q)
                    levers[i] = self.function_levers(q)
                except (ValueError, ArithmeticError, np.linalg.LinAlgError, RuntimeError):
                    # UnreachablePoseError is a ValueError: the chain does not assemble here
                    continue
                ok[i] = True
                for fn in self.functions:
                    strokes[fn][i] = st[fn]
        ok = ok & np.all(np.isfinite(levers), axis=(1, 2))
        levers[~ok] = np.nan
        for fn in self.functions:
            strokes[fn] = np.where(ok, strokes[fn], np.nan)
        return ok, strokes, levers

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
        use = np.flatnonzero(np.isfinite(pb) & np.isfinite(p4) & np.all(np.isfinite(f), axis=1))
        q, ok = self.solve_batch(pb[use], p4[use])   # the chain solved once for all poses
        for k, i in enumerate(use):
            if ok[k]:
                out[i] = self.oil_torques(q[k], f[i])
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
        S = self.reduction(q)
        # the reduction may come from its memo, and self.data may hold another configuration's
        # kinematics since (frame_placement, closure_residual): K3's rotation from q itself
        pin.forwardKinematics(self.model, self.data, q)
        R = self.data.oMi[self._jid[self.spec.j1]].rotation.copy()  # K3 -> K2
        d = []
        for e in (np.array([1.0, 0, 0]), np.array([0, 0, 1.0])):
            t = S.T @ self.joint_torques(q, base_specific_force=R @ e)
            d.append(t[0] - t[1])
        r = np.array([-d[1] / self.m_sum, 0.0, d[0] / self.m_sum])
        # a point mass m at r in K3: [r × m x̂]_y = m r_z, [r × m ẑ]_y = −m r_x
        n = float(np.linalg.norm(self.j2_position_k3))
        theta = (self.m_sum - self._j2_child_mass) * (n**2 + self.spec.box_height**2) / 12.0
        return ReducedModel(self.m_sum, r, theta)

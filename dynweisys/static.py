"""The static model: cylinder pressures → torques at the loader's main joints J1 and J2 (thesis 4.1).

Per sample and hydraulic function (all names come from the machine description):

1. validate the sensor pressures and the stroke velocity (flags, :mod:`dynweisys.flags`);
2. correct the line pressure drop between sensor and cylinder (eq. A.22, optional);
3. raw force F_raw = p_A A_A − p_B A_B summed over the function's cylinders (eq. 4.3);
4. friction F_friction = tanh(k_tanh v) (k1 F_sealPiston + k2 F_sealRod + k3) per cylinder
   (eqs. 4.7, 4.8, 4.11; optional) and F_cyl = F_raw − F_friction (eqs. 4.1, 4.2);
5. torques TQ1_meas, TQ2_meas at J1 and J2 from the function forces by virtual work through the
   closed chain, :meth:`dynweisys.model.LoaderModel.cylinder_torques` — generic for any
   machine; for the reference loader it equals the law-of-sines levers of eqs. 4.12–4.17.

Torque sign: generalized forces at J1/J2 about +y [N m], the sign of eq. 4.14 (a pushing boom
cylinder lifts the boom, i.e. drives φ_BM negative, so TQ1_meas < 0). The payload solver's
TQ of eq. 4.40 is −TQ_meas (eq. 4.41).

A sample whose inputs are bad, whose pose is unknown, or with a cylinder at an end stop
(4.1.1) gets NaN torques and a flag; arrays keep their length and nothing raises on bad data.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from dynweisys import hydraulics as hy
from dynweisys.flags import SampleFlag, reasons
from dynweisys.hydraulics import (
    DEFAULT_END_STROKE_MARGIN,
    DEFAULT_PRESSURE_RANGE,
    THESIS_FRICTION,
    FrictionCoefficients,
    LineDrop,
)

__all__ = ["StaticModel", "StaticResult"]



@dataclass
class StaticResult:
    """Output of :class:`StaticModel` (one sample: floats; a batch: ndarrays of equal length).

    Attributes
    ----------
    functions : tuple of str
        Hydraulic functions of the machine (keys of the dicts below).
    p_a, p_b : dict of str to float or ndarray
        Chamber pressures after the line-drop correction (eq. A.22) [Pa].
    f_raw : dict
        Raw function force F_raw, eq. 4.3, summed over the cylinders [N].
    f_friction : dict
        Friction of the function, eq. 4.11 summed over the cylinders (sign of v; 0 if friction
        compensation is off) [N].
    f_cyl : dict
        F_cyl = F_raw − F_friction, the force the structure sees [N].
    seal_piston, seal_rod : dict
        Seal loads of the function, F_sealPiston (fig. 4.10 rule) and F_sealRod (eq. 4.7), summed
        over the cylinders [N].
    lever_j1, lever_j2 : dict
        ∂TQ1/∂F, ∂TQ2/∂F: torque at J1 / J2 per newton of the function's cylinder force [m]
        (the levers of eqs. 4.14/4.17, generalised by virtual work); batch only, NaN where the
        pose is unknown.
    tq1_meas, tq2_meas : float or ndarray
        Torques at J1 and J2 from the cylinder forces (virtual work; sign of eq. 4.14) [N m];
        NaN where flagged.
    flags : SampleFlag or ndarray of int64
        Why a sample is invalid (0 = valid). Forces of a function are NaN where that
        function's pressures or velocity are flagged; they are kept where only the pose or an
        end stop makes the torques invalid.
    """

    functions: tuple[str, ...]
    p_a: dict = field(default_factory=dict)
    p_b: dict = field(default_factory=dict)
    f_raw: dict = field(default_factory=dict)
    f_friction: dict = field(default_factory=dict)
    f_cyl: dict = field(default_factory=dict)
    seal_piston: dict = field(default_factory=dict)
    seal_rod: dict = field(default_factory=dict)
    lever_j1: dict = field(default_factory=dict)
    lever_j2: dict = field(default_factory=dict)
    tq1_meas: float | np.ndarray = np.nan
    tq2_meas: float | np.ndarray = np.nan
    flags: int | np.ndarray = 0

    @property
    def valid(self):
        """True where the torques are valid (no flag set)."""
        f = np.asarray(self.flags)
        return bool(f == 0) if f.ndim == 0 else f == 0

    def reasons(self, index: int | None = None) -> list[str]:
        """Reasons why the sample (or sample ``index`` of a batch) is flagged."""
        f = np.asarray(self.flags)
        return reasons(int(f if f.ndim == 0 else f[index if index is not None else 0]))


class StaticModel:
    """Static model of thesis 4.1: pressures and pose → TQ1_meas, TQ2_meas.

    Parameters
    ----------
    loader_model : dynweisys.model.LoaderModel
        The machine's closed-chain model (pose solve, strokes, virtual-work reduction).
    friction : FrictionCoefficients or None
        Seal friction model, eq. 4.11 (default :data:`~dynweisys.hydraulics.THESIS_FRICTION`,
        eq. 4.10); None = uncompensated (F_cyl = F_raw).
    line_drop : LineDrop or None
        Line pressure drop between sensors and cylinders (A.8); None = off.
    end_stroke_margin : float
        Distance to an end stop within which a cylinder force is "not measurable" [m]
        (4.1.1, default 10 mm).
    pressure_range : (float, float)
        Accepted gauge pressure range of the sensors [Pa] (default −2 … 300 bar).
    min_pressure : float, optional
        The oil's cavitation pressure [Pa]: the line-drop correction takes no chamber below it
        (:func:`~dynweisys.hydraulics.chamber_pressures`).

    Raises
    ------
    ValueError
        On a negative margin or an empty/inverted pressure range.

    Examples
    --------
    >>> from dynweisys.model import LoaderModel
    >>> sm = StaticModel(LoaderModel(), friction=None)
    >>> r = sm.torques(0.0, 0.0, {"boom_a": 40e5, "boom_b": 5e5, "bucket_a": 10e5,
    ...                          "bucket_b": 10e5}, {"boom": 0.0, "bucket": 0.0})
    >>> r.valid, r.tq1_meas < 0
    (True, True)
    """

    def __init__(self, loader_model, friction: FrictionCoefficients | None = THESIS_FRICTION,
                 line_drop: LineDrop | None = None,
                 end_stroke_margin: float = DEFAULT_END_STROKE_MARGIN,
                 pressure_range: tuple[float, float] = DEFAULT_PRESSURE_RANGE, min_pressure: float | None = None):
        if not end_stroke_margin >= 0:
            raise ValueError(f"end_stroke_margin={end_stroke_margin} must be ≥ 0 [m]")
        lo, hi = (float(x) for x in pressure_range)
        if not lo < hi:
            raise ValueError(f"pressure_range={pressure_range} must be (min, max) with min < max [Pa]")
        if friction is not None and not isinstance(friction, FrictionCoefficients):
            raise TypeError("friction must be FrictionCoefficients or None")
        self.loader_model = loader_model
        self.spec = loader_model.spec
        self.functions = tuple(self.spec.functions)
        self.friction = friction
        self.line_drop = line_drop
        self.end_stroke_margin = float(end_stroke_margin)
        self.pressure_range = (lo, hi)
        self.min_pressure = min_pressure
        self._cyl = {fn: self.spec.cylinders_of(fn) for fn in self.functions}
        self._area_a = {fn: sum(c.area_a for c in cs) for fn, cs in self._cyl.items()}
        self._area_b = {fn: sum(c.area_b for c in cs) for fn, cs in self._cyl.items()}
        j1, j2 = self.spec.j1, self.spec.j2
        self._lim1 = loader_model.limits[j1]
        self._lim2 = loader_model.limits[j2]

    # ---------------------------------------------------------------------------------------
    def pressure_keys(self) -> list[str]:
        """Keys expected in the pressures mapping: ``f"{function}_a"``, ``f"{function}_b"``."""
        return [f"{fn}_{side}" for fn in self.functions for side in ("a", "b")]

    def _uses_velocity(self, fn: str) -> bool:
        return self.friction is not None or (self.line_drop is not None and not self.line_drop.is_off(fn))

    def torques(self, phi_bm: float, phi_4: float, pressures: Mapping[str, float],
                stroke_velocity: Mapping[str, float] | None = None,
                oil_temperature: float | None = None) -> StaticResult:
        """Static model for one sample.

        Parameters
        ----------
        phi_bm, phi_4 : float
            Boom angle at J1 and tool-carrier angle at J2 [rad].
        pressures : mapping of str to float
            Sensor gauge pressures ``"<function>_a"``, ``"<function>_b"`` [Pa]; a missing key
            or None is a missing pressure (flagged).
        stroke_velocity : mapping of str to float, optional
            Stroke velocity per function [m/s], positive extending; needed for friction and
            line-drop compensation (missing = flagged ``VELOCITY_INVALID`` if needed).
        oil_temperature : float, optional
            Oil temperature [K] for the line drop's viscosity (None/NaN: as calibrated).

        Returns
        -------
        StaticResult
            Scalars; ``flags`` a :class:`~dynweisys.flags.SampleFlag`.
        """
        p1 = {k: [np.nan if v is None else v] for k, v in dict(pressures).items()}
        v1 = None if stroke_velocity is None else {
            k: [np.nan if v is None else v] for k, v in dict(stroke_velocity).items()}
        r = self.torques_batch([phi_bm], [phi_4], p1, v1,
                               None if oil_temperature is None else [oil_temperature])
        return StaticResult(
            functions=r.functions,
            p_a={k: float(v[0]) for k, v in r.p_a.items()},
            p_b={k: float(v[0]) for k, v in r.p_b.items()},
            f_raw={k: float(v[0]) for k, v in r.f_raw.items()},
            f_friction={k: float(v[0]) for k, v in r.f_friction.items()},
            f_cyl={k: float(v[0]) for k, v in r.f_cyl.items()},
            tq1_meas=float(r.tq1_meas[0]),
            tq2_meas=float(r.tq2_meas[0]),
            flags=SampleFlag(int(r.flags[0])),
        )

    def torques_batch(self, phi_bm, phi_4, pressures: Mapping[str, np.ndarray],
                      stroke_velocity: Mapping[str, np.ndarray] | None = None,
                      oil_temperature=None, kinematics: Mapping[str, np.ndarray] | None = None) -> StaticResult:
        """Static model for a series of samples (same length out, flags per sample).

        Parameters
        ----------
        phi_bm, phi_4 : array_like (n,)
            Boom angle at J1 and tool-carrier angle at J2 [rad]; NaN = pose unknown.
        pressures : mapping of str to array_like (n,)
            Sensor gauge pressures ``"<function>_a"``, ``"<function>_b"`` [Pa].
        stroke_velocity : mapping of str to array_like (n,), optional
            Stroke velocity per function [m/s], positive extending.
        oil_temperature : array_like (n,) or float, optional
            Oil temperature [K] (recording channel ``oil_temp``): the laminar line drop scales
            with the viscosity (eq. A.19, :class:`~dynweisys.hydraulics.LineDrop`); None or NaN
            uses the line drop as calibrated.
        kinematics : mapping of str to array_like (n,), optional
            The strokes and levers of exactly these poses, ``stroke_<function>``,
            ``lever_j1_<function>`` and ``lever_j2_<function>``, as
            :meth:`~dynweisys.position.PositionDetector.run` returns them: the chain is then not
            solved again (the weigher's batch path). NaN = the chain does not assemble there.

        Returns
        -------
        StaticResult
            Arrays of length n; ``flags`` int64.

        Raises
        ------
        ValueError
            If the given arrays differ in length (a programming error, not a data error).

        Notes
        -----
        Eqs. 4.1–4.3, 4.7, 4.8, 4.11 (friction), A.22 (line drop), 4.1.1 (end strokes) and the
        virtual-work reduction that generalises eqs. 4.12–4.17, on whole arrays. The poses are
        solved together (:meth:`~dynweisys.model.LoaderModel.kinematics_batch`), unless
        ``kinematics`` gives their strokes and levers.
        """
        phi_bm = np.atleast_1d(np.asarray(phi_bm, dtype=float))
        phi_4 = np.atleast_1d(np.asarray(phi_4, dtype=float))
        n = phi_bm.shape[0]

        def series(x, what):
            arr = np.atleast_1d(np.asarray(np.nan if x is None else x, dtype=float))
            if arr.shape == (1,) and n != 1:
                arr = np.full(n, arr[0])
            if arr.shape != (n,):
                raise ValueError(f"{what} has shape {arr.shape}, expected ({n},) like phi_bm")
            return arr

        phi_4 = series(phi_4, "phi_4")
        temp = None if oil_temperature is None else series(oil_temperature, "oil_temperature")
        flags = np.zeros(n, dtype=np.int64)
        nan = np.full(n, np.nan)
        res = StaticResult(functions=self.functions)

        for fn in self.functions:
            fflags = np.zeros(n, dtype=np.int64)
            p_meas = {}
            for side in ("a", "b"):
                key = f"{fn}_{side}"
                p = series(pressures.get(key), f"pressure {key!r}") if key in pressures else nan.copy()
                fflags |= hy.pressure_flags(p, self.pressure_range)
                p_meas[side] = p
            if self._uses_velocity(fn):
                v = (series(stroke_velocity.get(fn), f"stroke velocity {fn!r}")
                     if stroke_velocity is not None and fn in stroke_velocity else nan.copy())
                fflags |= hy.velocity_flags(v)
                v = np.where(np.isfinite(v), v, 0.0)
            else:
                v = np.zeros(n)
            ld = self.line_drop if self.line_drop is not None and not self.line_drop.is_off(fn) else None
            if ld is not None:
                p_a, p_b = ld.chamber_pressures(fn, p_meas["a"], p_meas["b"], v, self._area_a[fn],
                                                self._area_b[fn], temp, self.min_pressure)
            else:
                p_a, p_b = p_meas["a"], p_meas["b"]
            f_raw = hy.function_raw_force(p_a, p_b, self._cyl[fn])
            if self.friction is not None:
                f_fr = hy.function_friction_force(p_a, p_b, v, self._cyl[fn], self.friction)
            else:
                f_fr = np.zeros(n)
            if ld is not None:
                f_fr = f_fr + ld.viscous_force(fn, v)
            bad = fflags != 0
            res.p_a[fn] = np.where(bad, np.nan, p_a)
            res.p_b[fn] = np.where(bad, np.nan, p_b)
            res.f_raw[fn] = np.where(bad, np.nan, f_raw)
            res.f_friction[fn] = np.where(bad, np.nan, f_fr)
            res.f_cyl[fn] = np.where(bad, np.nan, f_raw - f_fr)
            res.seal_piston[fn] = np.where(bad, np.nan, sum(hy.seal_load_piston(p_a, p_b, c.area_seal_piston)
                                                            for c in self._cyl[fn]))
            res.seal_rod[fn] = np.where(bad, np.nan, sum(hy.seal_load_rod(p_b, c.area_seal_rod) for c in self._cyl[fn]))
            res.lever_j1[fn], res.lever_j2[fn] = nan.copy(), nan.copy()
            flags |= fflags

        # pose: finite and inside the J1/J2 ranges of the machine description
        (lo1, hi1), (lo2, hi2) = self._lim1, self._lim2
        with np.errstate(invalid="ignore"):
            pose_ok = (np.isfinite(phi_bm) & np.isfinite(phi_4)
                       & (phi_bm >= lo1 - 1e-9) & (phi_bm <= hi1 + 1e-9)
                       & (phi_4 >= lo2 - 1e-9) & (phi_4 <= hi2 + 1e-9))
        flags[~pose_ok] |= int(SampleFlag.POSITION_UNKNOWN)

        tq1, tq2 = nan.copy(), nan.copy()
        lm = self.loader_model
        nf = len(lm.functions)
        if kinematics is not None:
            def given(k):
                return series(kinematics[k], f"kinematics {k!r}")
            strokes = {fn: given(f"stroke_{fn}") for fn in lm.functions}
            levers = np.array([[given(f"lever_j{j}_{fn}") for fn in lm.functions] for j in (1, 2)])  # (2, nf, n)
        else:
            strokes = {fn: nan.copy() for fn in lm.functions}
            levers = np.full((2, nf, n), np.nan)
            idx = np.flatnonzero(pose_ok)
            _, sb, lev = lm.kinematics_batch(phi_bm[idx], phi_4[idx])
            for fn in lm.functions:
                strokes[fn][idx] = sb[fn]
            levers[:, :, idx] = lev.transpose(1, 2, 0)
        kin_ok = pose_ok & np.all(np.isfinite(levers), axis=(0, 1))
        flags[pose_ok & ~kin_ok] |= int(SampleFlag.POSITION_UNKNOWN)
        for k, fn in enumerate(lm.functions):
            if fn in res.lever_j1:
                res.lever_j1[fn] = np.where(kin_ok, levers[0, k], np.nan)
                res.lever_j2[fn] = np.where(kin_ok, levers[1, k], np.nan)
        for fn, cs in self._cyl.items():
            s = strokes[fn]
            at_end = ~np.isfinite(s)
            for c in cs:
                at_end |= np.asarray(hy.end_stroke(s, c.stroke_min, c.stroke_max, self.end_stroke_margin), dtype=bool)
            flags[kin_ok & at_end] |= int(SampleFlag.END_STROKE)
        go = kin_ok & (flags == 0)
        if np.any(go):
            # = lm.cylinder_torques(q, forces): virtual work is linear in the forces, and the
            # levers are its per-newton columns
            f_cyl = np.array([res.f_cyl[fn][go] for fn in lm.functions])  # (nf, m)
            tq = np.einsum("jfm,fm->jm", levers[:, :, go], f_cyl)
            tq1[go], tq2[go] = tq[0], tq[1]

        res.tq1_meas, res.tq2_meas, res.flags = tq1, tq2, flags
        return res

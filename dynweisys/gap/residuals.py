"""Residual tables: what the weighing estimator computed, sample by sample, next to the known truth.

A :class:`ResidualTable` is the input of the gap diagnosis. It holds, per sample, the estimator's
measured and modelled torques at J1 and J2, the payload denominator, the pose and its rates, the
cylinder strokes, pressures and seal loads, the IMU channels, and what a real user knows about the
truth: the mass of the test weight on the tool (0 for the empty loader). Several recordings can be
concatenated; ``recording_id`` tells them apart (time derivatives and filters never cross a
recording boundary).

Stage residuals (where the gap shows)
-------------------------------------
With ΔTQ_k = TQk_meas − TQk_model and the payload solver m = (ΔTQ1 − ΔTQ2) / D (eq. 4.42/4.48,
D = [r_N × f_L]_y the denominator):

- ``r_diff = ΔTQ1 − ΔTQ2 − m_true · D`` [N m]: the torque residual that the payload sees;
- ``e = r_diff / D`` [kg]: the instantaneous payload error (what :mod:`dynweisys.gap.diagnose`
  explains); ``payload_error = m_est − m_true`` [kg] is the estimator's reported error
  (after its filters);
- ``r_j1 = ΔTQ1 − m_true · τ1`` and ``r_j2 = ΔTQ2 − m_true · τ2`` [N m] where the payload torques per
  kilogram τ1, τ2 [N m/kg] are given; without them, only where the loader is empty (else NaN).

Constructing from plain arrays
------------------------------
:meth:`ResidualTable.from_dict` takes one flat mapping of names to arrays (see its docstring for the
names), so that the Weigher can be plugged in without depending on this module's classes.

Examples
--------
>>> import numpy as np
>>> n = 4
>>> t = ResidualTable.from_dict({
...     "time": np.arange(n) * 0.01, "payload_true": np.zeros(n), "payload_est": np.ones(n),
...     "tq1_meas": np.full(n, 10.0), "tq2_meas": np.zeros(n), "tq1_model": np.full(n, 9.0),
...     "tq2_model": np.zeros(n), "denominator": np.full(n, 1.0), "phi_bm": np.zeros(n),
...     "phi_4": np.zeros(n), "stroke_boom": np.ones(n), "v_boom": np.zeros(n)})
>>> t.functions
('boom',)
>>> float(stage_residuals(t)["e"][0])
1.0
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields, replace

import numpy as np
from scipy import signal

__all__ = [
    "GRAVITY",
    "ResidualTable",
    "stage_residuals",
    "per_recording",
    "time_derivative",
    "sample_rate",
    "filled",
    "lowpass",
    "from_weigh_result",
]

#: Standard gravity [m/s²].
GRAVITY = 9.80665
#: Seal area used when seal loads are derived from pressures without the machine's seal
#: geometry [m²] (only the scale of the seal-friction coefficients depends on it).
NOMINAL_SEAL_AREA = 1e-3

_SCALARS = (
    "time", "payload_true", "payload_est", "tq1_meas", "tq2_meas", "tq1_model", "tq2_model",
    "denominator", "phi_bm", "phi_4", "dphi_bm", "dphi_4", "ddphi_bm", "ddphi_4", "tilt",
)
_OPTIONAL_SCALARS = ("payload_torque_j1", "payload_torque_j2", "specific_force_x", "specific_force_z",
                     "boom_specific_force_x", "boom_specific_force_z", "boom_omega", "boom_domega",
                     "oil_torque_j1", "oil_torque_j2")
_DICTS = {
    # from_dict prefix -> attribute
    "stroke_": "stroke",
    "v_": "stroke_velocity",
    "seal_piston_": "seal_load_piston",
    "seal_rod_": "seal_load_rod",
    "lever_j1_": "lever_j1",
    "lever_j2_": "lever_j2",
    "force_": "force",
    "sens_": "sensitivity",
}


def _arr(x, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"column {name!r} has shape {a.shape}, expected ({n},)")
    return a


@dataclass
class ResidualTable:
    """Per-sample estimator outputs and inputs for the gap diagnosis (SI units).

    Attributes
    ----------
    time : ndarray (n,)
        Sample time within its recording [s].
    payload_true : ndarray (n,)
        Known payload (test weight; 0 for the empty loader; NaN if unknown) [kg].
    payload_est : ndarray (n,)
        The estimator's payload [kg].
    tq1_meas, tq2_meas : ndarray (n,)
        Torques at J1, J2 from the cylinder pressures (static model, friction-compensated) [N m].
    tq1_model, tq2_model : ndarray (n,)
        Torques of the empty loader's multi-body model driven by the IMU base motion [N m].
    denominator : ndarray (n,)
        Payload denominator D = [r_N × f_L]_y of eq. 4.42/4.48, so that m = (ΔTQ1 − ΔTQ2) / D
        [N m/kg].
    phi_bm, phi_4 : ndarray (n,)
        Boom angle (K3 vs K2) and tool-carrier angle relative to the boom [rad].
    dphi_bm, dphi_4, ddphi_bm, ddphi_4 : ndarray (n,)
        Their rates [rad/s] and angular accelerations [rad/s²] (0 if not given).
    tilt : ndarray (n,)
        Chassis pitch against gravity about +y (same sense as φ_BM) [rad] (0 if not given).
    stroke, stroke_velocity : dict of str to ndarray (n,)
        Cylinder stroke [m] and stroke velocity [m/s] per hydraulic function.
    pressure : dict of str to ndarray (n,)
        Measured pressures ``p_{function}_{a|b}`` [Pa].
    seal_load_piston, seal_load_rod : dict of str to ndarray (n,)
        Seal loads of eq. 4.7/4.8 per function [N] (0 if not given).
    lever_j1, lever_j2 : dict of str to ndarray (n,)
        ∂TQ1/∂F and ∂TQ2/∂F: torque at J1/J2 per newton of cylinder force of a function [m].
        Without them, force-level signature columns enter with a constant lever (absorbed into
        the fitted coefficient).
    force : dict of str to ndarray (n,)
        Cylinder force from the pressures per function (the static model's raw force, before
        friction compensation) [N]; empty if not given (:meth:`cylinder_forces` then derives
        it from the torques and levers).
    sensitivity : dict of str to ndarray (n,)
        ``num_<angle>`` [N m/rad] and ``den_<angle>`` [N m/(kg rad)]: how the payload numerator
        and denominator move with the angle the IMUs give (``phi_bm``, ``phi_4``, ``gravity``;
        :meth:`dynweisys.weigher.Weigher.angle_sensitivities`); empty if not given.
    imu : dict of str to ndarray (n,)
        IMU channels in recording names (``s3_ax``, ``s3_az``, ``s3_gy`` …) [m/s², rad/s].
    valid : ndarray of bool (n,)
        Samples the estimator marked valid.
    recording_id : ndarray of int (n,)
        Index of the recording each sample belongs to.
    recording_names : tuple of str
        Name of each recording id.
    payload_torque_j1, payload_torque_j2 : ndarray (n,) or None
        Payload torque per kilogram at J1 / J2 [N m/kg], if the estimator provides it.
    specific_force_x, specific_force_z : ndarray (n,) or None
        The estimator's specific force f_L at the assumed payload point in boom axes K3
        (eq. 4.25; x along the boom, z up) [m/s²], if it provides it (the swinging-payload
        signature reads the direction a hanging load would take from it).
    boom_specific_force_x, boom_specific_force_z, boom_omega, boom_domega : ndarray (n,) or None
        The boom's motion the estimator's model torques came from, in K3 axes: specific force
        at J1 [m/s²], absolute pitch rate [rad/s] and acceleration [rad/s²] (eq. 2.16, 4.23), if
        it provides them (the mass signatures: a mass on the boom adds h × f_J1 + I·ω̇).
    oil_torque_j1, oil_torque_j2 : ndarray (n,) or None
        TQ1, TQ2 that the cylinders' oil needs per unit of its density [N m per kg/m³], from
        the estimator's model (``Weigher.run(..., oil_torques=True)``; the oil-mass signature).
    """

    time: np.ndarray
    payload_true: np.ndarray
    payload_est: np.ndarray
    tq1_meas: np.ndarray
    tq2_meas: np.ndarray
    tq1_model: np.ndarray
    tq2_model: np.ndarray
    denominator: np.ndarray
    phi_bm: np.ndarray
    phi_4: np.ndarray
    dphi_bm: np.ndarray
    dphi_4: np.ndarray
    ddphi_bm: np.ndarray
    ddphi_4: np.ndarray
    tilt: np.ndarray
    stroke: dict = field(default_factory=dict)
    stroke_velocity: dict = field(default_factory=dict)
    pressure: dict = field(default_factory=dict)
    seal_load_piston: dict = field(default_factory=dict)
    seal_load_rod: dict = field(default_factory=dict)
    lever_j1: dict = field(default_factory=dict)
    lever_j2: dict = field(default_factory=dict)
    force: dict = field(default_factory=dict)
    sensitivity: dict = field(default_factory=dict)
    imu: dict = field(default_factory=dict)
    valid: np.ndarray | None = None
    recording_id: np.ndarray | None = None
    recording_names: tuple = ()
    payload_torque_j1: np.ndarray | None = None
    payload_torque_j2: np.ndarray | None = None
    specific_force_x: np.ndarray | None = None
    specific_force_z: np.ndarray | None = None
    boom_specific_force_x: np.ndarray | None = None
    boom_specific_force_z: np.ndarray | None = None
    boom_omega: np.ndarray | None = None
    boom_domega: np.ndarray | None = None
    oil_torque_j1: np.ndarray | None = None
    oil_torque_j2: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = np.asarray(self.time).shape[0]
        for name in _SCALARS:
            setattr(self, name, _arr(getattr(self, name), n, name))
        for name in _OPTIONAL_SCALARS:
            if getattr(self, name) is not None:
                setattr(self, name, _arr(getattr(self, name), n, name))
        for attr in ("stroke", "stroke_velocity", "pressure", "seal_load_piston", "seal_load_rod",
                     "lever_j1", "lever_j2", "force", "sensitivity", "imu"):
            d = getattr(self, attr)
            setattr(self, attr, {k: _arr(v, n, f"{attr}[{k}]") for k, v in d.items()})
        self.valid = (np.ones(n, bool) if self.valid is None
                      else np.asarray(self.valid, bool).reshape(n))
        self.recording_id = (np.zeros(n, int) if self.recording_id is None
                             else np.asarray(self.recording_id, int).reshape(n))
        if not self.recording_names:
            self.recording_names = tuple(f"rec{i}" for i in range(int(self.recording_id.max()) + 1
                                                                    if n else 0))

    # -- construction -----------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: Mapping[str, np.ndarray], *, recording_id=None,
                  recording_name: str | None = None) -> ResidualTable:
        """Build a table from one flat mapping of names to arrays (SI units).

        Parameters
        ----------
        data : mapping of str to array_like (n,)
            Required: ``time`` [s], ``payload_true`` [kg], ``payload_est`` [kg], ``tq1_meas``,
            ``tq2_meas``, ``tq1_model``, ``tq2_model`` [N m], ``denominator`` [N m/kg],
            ``phi_bm``, ``phi_4`` [rad]. Optional (0 if missing): ``dphi_bm``, ``dphi_4``
            [rad/s], ``ddphi_bm``, ``ddphi_4`` [rad/s²] (derived from the angles by finite
            differences when missing), ``tilt`` [rad]. Per hydraulic function ``fn``:
            ``stroke_fn`` [m], ``v_fn`` [m/s], ``seal_piston_fn``, ``seal_rod_fn`` [N],
            ``lever_j1_fn``, ``lever_j2_fn`` [m], ``force_fn`` [N], ``p_fn_a``, ``p_fn_b``
            [Pa]; ``sens_num_<angle>``, ``sens_den_<angle>`` (:attr:`sensitivity`). IMU channels
            ``s2_ax`` … ``s4_gy`` [m/s², rad/s]. ``valid`` (bool), ``payload_torque_j1``,
            ``payload_torque_j2`` [N m/kg], ``specific_force_x``, ``specific_force_z`` [m/s²],
            ``oil_torque_j1``, ``oil_torque_j2`` [N m per kg/m³].
        recording_id : int or array_like, optional
            Recording index per sample (default: ``data["recording_id"]`` or 0).
        recording_name : str, optional
            Name of the (single) recording.

        Returns
        -------
        ResidualTable
        """
        d = dict(data)
        n = np.asarray(d["time"]).shape[0]
        kw: dict = {}
        missing = [k for k in ("time", "payload_true", "payload_est", "tq1_meas", "tq2_meas",
                               "tq1_model", "tq2_model", "denominator", "phi_bm", "phi_4")
                   if k not in d]
        if missing:
            raise KeyError(f"ResidualTable.from_dict: missing columns {missing}")
        for k in _SCALARS:
            kw[k] = d.pop(k, None)
        t = np.asarray(kw["time"], float)
        rid = d.pop("recording_id", recording_id)
        rid = np.zeros(n, int) if rid is None else np.broadcast_to(np.asarray(rid, int), (n,))
        for ang in ("bm", "4"):
            if kw[f"dphi_{ang}"] is None:
                kw[f"dphi_{ang}"] = _grouped_gradient(np.asarray(kw[f"phi_{ang}"], float), t, rid)
            if kw[f"ddphi_{ang}"] is None:
                kw[f"ddphi_{ang}"] = _grouped_gradient(np.asarray(kw[f"dphi_{ang}"], float), t,
                                                       rid)
        if kw["tilt"] is None:
            kw["tilt"] = 0.0
        for k in _OPTIONAL_SCALARS:
            kw[k] = d.pop(k, None)
        valid = d.pop("valid", None)
        dicts: dict[str, dict] = {a: {} for a in _DICTS.values()}
        pressure, imu = {}, {}
        for k, v in d.items():
            if k.startswith("p_") and (k.endswith("_a") or k.endswith("_b")):
                pressure[k] = v
                continue
            for prefix, attr in _DICTS.items():
                if k.startswith(prefix):
                    dicts[attr][k[len(prefix):]] = v
                    break
            else:
                if k[:1] == "s" and "_" in k:
                    imu[k] = v
        names = (recording_name,) if recording_name else ()
        return cls(**kw, **dicts, pressure=pressure, imu=imu, valid=valid, recording_id=rid,
                   recording_names=names)

    @classmethod
    def concat(cls, tables: Iterable[ResidualTable]) -> ResidualTable:
        """Concatenate tables; each input's recordings get new, distinct ids.

        Dictionary columns present in only some tables are filled with NaN elsewhere.
        """
        tables = list(tables)
        if len(tables) == 1:
            return tables[0]
        out: dict = {}
        rids, names, offset = [], [], 0
        for tb in tables:
            rids.append(tb.recording_id + offset)
            k = int(tb.recording_id.max()) + 1 if len(tb) else 0
            nm = list(tb.recording_names) + [f"rec{offset + i}" for i in range(len(
                tb.recording_names), k)]
            names += nm[:k]
            offset += k
        for f in fields(cls):
            name = f.name
            if name in ("recording_id", "recording_names"):
                continue
            vals = [getattr(tb, name) for tb in tables]
            if isinstance(vals[0], dict):
                keys = sorted(set().union(*[v.keys() for v in vals]))
                out[name] = {key: np.concatenate([v.get(key, np.full(len(tb), np.nan))
                                                  for v, tb in zip(vals, tables, strict=True)])
                             for key in keys}
            elif name in _OPTIONAL_SCALARS:
                out[name] = (None if all(v is None for v in vals) else np.concatenate(
                    [np.full(len(tb), np.nan) if v is None else v
                     for v, tb in zip(vals, tables, strict=True)]))
            else:
                out[name] = np.concatenate(vals)
        return cls(**out, recording_id=np.concatenate(rids), recording_names=tuple(names))

    # -- views ------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.time.shape[0])

    @property
    def functions(self) -> tuple[str, ...]:
        """Hydraulic functions with a stroke velocity (e.g. ``('boom', 'bucket')``)."""
        return tuple(sorted(self.stroke_velocity))

    @property
    def phi_gravity(self) -> np.ndarray:
        """Boom angle against gravity φ_BM + tilt [rad] (sense of eq. 2.3)."""
        return self.phi_bm + self.tilt

    @property
    def load(self) -> np.ndarray:
        """The payload a signature may use: the known test weight, else the estimate [kg].

        The diagnosis uses what the user knows (so that no signature contains the residual
        itself); a :class:`~dynweisys.gap.diagnose.Correction` at weighing time uses the
        estimate.
        """
        m = self.payload_true.copy()
        bad = ~np.isfinite(m)
        m[bad] = self.payload_est[bad]
        return m

    def cylinder_forces(self) -> dict[str, np.ndarray]:
        """Cylinder force per function [N]: :attr:`force` where given, else solved from
        TQ1_meas, TQ2_meas and the levers (TQk = Σ_fn lever_jk[fn]·F_fn; needs as many
        functions as joints, i.e. two); empty when neither is possible."""
        fns = self.functions
        if fns and all(fn in self.force for fn in fns):
            return {fn: self.force[fn] for fn in fns}
        if len(fns) != 2 or not all(fn in self.lever_j1 and fn in self.lever_j2 for fn in fns):
            return {}
        a, b = fns
        l1a, l2a, l1b, l2b = (self.lever_j1[a], self.lever_j2[a], self.lever_j1[b],
                              self.lever_j2[b])
        det = l1a * l2b - l1b * l2a
        with np.errstate(divide="ignore", invalid="ignore"):
            fa = np.where(np.abs(det) > 1e-9, (self.tq1_meas * l2b - self.tq2_meas * l1b) / det,
                          np.nan)
            fb = np.where(np.abs(det) > 1e-9, (l1a * self.tq2_meas - l2a * self.tq1_meas) / det,
                          np.nan)
        return {a: fa, b: fb}

    def subset(self, mask) -> ResidualTable:
        """The rows selected by a boolean mask or an index array."""
        idx = np.asarray(mask)
        kw = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, dict):
                kw[f.name] = {k: a[idx] for k, a in v.items()}
            elif isinstance(v, np.ndarray):
                kw[f.name] = v[idx]
            else:
                kw[f.name] = v
        return replace(self, **kw)

    def with_payload_est(self, payload_est) -> ResidualTable:
        """Copy with another payload estimate (the test and correction helpers use this)."""
        return replace(self, payload_est=np.asarray(payload_est, float).copy())


def _grouped_gradient(x: np.ndarray, t: np.ndarray, rid: np.ndarray) -> np.ndarray:
    out = np.zeros_like(x, dtype=float)
    for r in np.unique(rid):
        sel = np.flatnonzero(rid == r)
        if sel.size >= 2:
            out[sel] = np.gradient(x[sel], t[sel])
    return out


def per_recording(table: ResidualTable, func, *arrays) -> np.ndarray:
    """Apply ``func(time, *arrays)`` to each recording's slice and reassemble.

    Used for time derivatives and filters, so that none crosses a recording boundary.

    Parameters
    ----------
    table : ResidualTable
    func : callable
        ``func(t, *xs) -> ndarray`` of the slice's length (or (len, k)).
    *arrays : ndarray (n,)

    Returns
    -------
    ndarray (n,) or (n, k)
    """
    out = None
    for r in np.unique(table.recording_id):
        sel = np.flatnonzero(table.recording_id == r)
        res = np.asarray(func(table.time[sel], *[a[sel] for a in arrays]), float)
        if out is None:
            out = np.zeros((len(table),) + res.shape[1:])
        out[sel] = res
    return out if out is not None else np.zeros(0)


def time_derivative(table: ResidualTable, x: np.ndarray) -> np.ndarray:
    """d/dt of a column, by central differences within each recording [unit/s]."""
    def grad(t, a):
        return np.gradient(a, t) if a.size >= 2 else np.zeros_like(a)
    return per_recording(table, grad, np.asarray(x, float))


def sample_rate(table: ResidualTable) -> float:
    """Sample rate of the table [Hz]: the median over recordings of their median sample step."""
    dts = []
    for r in np.unique(table.recording_id):
        t = table.time[table.recording_id == r]
        if t.size > 1:
            dts.append(np.median(np.diff(t)))
    return 1.0 / float(np.median(dts)) if dts else 1.0


def filled(x: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """x with unusable samples replaced by linear interpolation (0 if none usable)."""
    if not ok.any():
        return np.zeros_like(x)
    idx = np.arange(x.size)
    return np.interp(idx, idx[ok], x[ok])


def lowpass(table: ResidualTable, x: np.ndarray, cutoff_hz: float, *, fill_gaps: bool = False) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass within each recording (no lag is introduced).

    NaN samples become 0 before filtering, or with ``fill_gaps`` are bridged by linear
    interpolation within the recording (so that a gap does not ring as a step to 0). Recordings
    shorter than 16 samples (NaN → 0) and a cut-off at or above Nyquist pass unfiltered.
    """
    fs = sample_rate(table)
    x = np.asarray(x, float)
    sos = signal.butter(2, cutoff_hz, fs=fs, output="sos") if cutoff_hz < 0.5 * fs else None

    def f(t, a):
        if a.size <= 15:
            return np.nan_to_num(a)
        a = filled(a, np.isfinite(a)) if fill_gaps else np.nan_to_num(a)
        return signal.sosfiltfilt(sos, a) if sos is not None else a
    return per_recording(table, f, x)


def stage_residuals(table: ResidualTable) -> dict[str, np.ndarray]:
    """Stage-by-stage residuals of the weighing chain.

    Parameters
    ----------
    table : ResidualTable

    Returns
    -------
    dict of str to ndarray (n,)
        ``dtq1``, ``dtq2``: ΔTQk = TQk_meas − TQk_model [N m]; ``r_j1``, ``r_j2`` [N m]
        (payload torque at the joint removed where known, else only where empty, else NaN);
        ``r_diff`` = ΔTQ1 − ΔTQ2 − m_true·D [N m]; ``e`` = r_diff / D, the instantaneous
        payload error [kg]; ``payload_error`` = m_est − m_true [kg].

    Notes
    -----
    The payload solver is m = (ΔTQ1 − ΔTQ2)/D (eq. 4.42, 4.48), so ``e`` equals m_est − m_true
    when the estimator reports the unfiltered solution.
    """
    dtq1 = table.tq1_meas - table.tq1_model
    dtq2 = table.tq2_meas - table.tq2_model
    m = table.payload_true
    empty = np.isfinite(m) & (m == 0)
    if table.payload_torque_j1 is not None:
        r_j1 = dtq1 - m * table.payload_torque_j1
    else:
        r_j1 = np.where(empty, dtq1, np.nan)
    if table.payload_torque_j2 is not None:
        r_j2 = dtq2 - m * table.payload_torque_j2
    else:
        r_j2 = np.where(empty, dtq2, np.nan)
    r_diff = dtq1 - dtq2 - m * table.denominator
    with np.errstate(divide="ignore", invalid="ignore"):
        e = r_diff / table.denominator
    return {"dtq1": dtq1, "dtq2": dtq2, "r_j1": r_j1, "r_j2": r_j2, "r_diff": r_diff, "e": e,
            "payload_error": table.payload_est - m}


def from_weigh_result(result, payload, recording=None, *, recording_name: str | None = None
                      ) -> ResidualTable:
    """Residual table from a :class:`dynweisys.weigher.WeighResult` (duck-typed).

    Parameters
    ----------
    result : WeighResult
        ``time``, ``mass``, ``valid`` and ``signals`` (``tq1_meas``, ``tq2_meas``,
        ``model_difference``, ``denominator``, ``phi_bm``, ``phi_4``, ``tilt``,
        ``stroke_<fn>``, ``stroke_velocity_<fn>``).
    payload : float or array_like (n,)
        Known payload (test weight; 0 for the empty loader) [kg].
    recording : Recording, optional
        The weighed recording: its pressures ``p_<fn>_<a|b>`` and IMU channels are copied.
    recording_name : str, optional

    Returns
    -------
    ResidualTable
        With the full model (``Weigher(model="full")``) the Weigher reports TQ1_model and
        TQ2_model one by one and ``r_j1``/``r_j2`` are meaningful. The reduced model (eq. 4.48)
        gives only the *difference* TQ1_model − TQ2_model: it is stored as ``tq1_model`` with
        ``tq2_model = 0``, so ``r_diff``, ``e`` and every signature are right, while the
        per-joint residuals are not. Seal loads, levers and raw cylinder forces are the static
        model's (``seal_piston_<fn>``, ``seal_rod_<fn>``, ``lever_j1_<fn>``, ``lever_j2_<fn>``,
        ``f_raw_<fn>`` → :attr:`ResidualTable.force`); the ``sens_*`` signals of
        ``Weigher.run(..., angle_sensitivities=True)`` → :attr:`ResidualTable.sensitivity` (the IMU
        signatures use them); for an
        older result without them the seal loads come from the recording's pressures with
        :data:`NOMINAL_SEAL_AREA` (|p_a − p_b|·A, p_b·A; the fitted coefficients absorb the
        true areas) and force-level columns enter with a constant lever. Rates and
        accelerations are the Weigher's (``dphi_*``, ``ddphi_*``: gyro differences, 2.6.5); a
        result without them gets finite differences of the angles, which on the plant's
        diagnosis protocol (ideal sensors, 1024 kg) were off by 2.7 rad/s² RMS in φ̈_BM and
        0.11 rad/s in φ̇_4 against the gyros' 0.4 rad/s² and 0.000 rad/s: the observer's
        accelerometer corrections jump when the boom starts and stops.
    """
    s = result.signals
    n = len(result.time)
    d = {"time": np.asarray(result.time, float),
         "payload_true": np.broadcast_to(np.asarray(payload, float), (n,)).copy(),
         "payload_est": np.asarray(result.mass, float),
         "tq1_meas": s["tq1_meas"], "tq2_meas": s["tq2_meas"],
         "tq1_model": s.get("tq1_model", s["model_difference"]),
         "tq2_model": s.get("tq2_model", np.zeros(n)),
         "denominator": s["denominator"], "phi_bm": s["phi_bm"], "phi_4": s["phi_4"],
         "tilt": np.nan_to_num(np.asarray(s.get("tilt", np.zeros(n)), float))}
    for k, v in s.items():
        if k.startswith("stroke_velocity_"):
            d["v_" + k[len("stroke_velocity_"):]] = v
        elif k.startswith("stroke_"):
            d[k] = v
        elif k.startswith(("lever_j1_", "lever_j2_")):
            d[k] = _filled_nan(np.asarray(v, float))  # levers are smooth in the pose
        elif k.startswith(("seal_piston_", "seal_rod_")):
            d[k] = np.nan_to_num(np.asarray(v, float))
        elif k.startswith("f_raw_"):   # force from the pressures (before friction compensation)
            d["force_" + k[len("f_raw_"):]] = np.asarray(v, float)
        elif k.startswith("sens_"):    # Weigher.run(..., angle_sensitivities=True)
            d[k] = np.nan_to_num(np.asarray(v, float))
        elif k in ("specific_force_x", "specific_force_z"):   # f_L in K3 (eq. 4.25)
            d[k] = np.asarray(v, float)
        elif k.startswith("boom_") or k in ("dphi_bm", "dphi_4", "ddphi_bm", "ddphi_4",
                                            "oil_torque_j1", "oil_torque_j2"):
            # the boom's motion (K3), gyro rates (2.6.5), the oil torques
            # (Weigher.run(..., oil_torques=True)): smooth, gaps filled
            d[k] = _filled_nan(np.asarray(v, float))
    if recording is not None:
        for k, v in recording.channels.items():
            if (k.startswith("p_") and k[-2:] in ("_a", "_b")) or k[:1] == "s" and "_" in k:
                d[k] = np.asarray(v, float)
        for fn in [k[2:] for k in d if k.startswith("v_")]:
            pa, pb = d.get(f"p_{fn}_a"), d.get(f"p_{fn}_b")
            if pa is not None and pb is not None and f"seal_piston_{fn}" not in d:
                # eq. 4.7/4.8 with a nominal seal area: the coefficients absorb the true area
                d[f"seal_piston_{fn}"] = np.nan_to_num(np.abs(pa - pb)) * NOMINAL_SEAL_AREA
                d[f"seal_rod_{fn}"] = np.nan_to_num(pb) * NOMINAL_SEAL_AREA
    for k in ("phi_bm", "phi_4"):
        d[k] = _filled_nan(np.asarray(d[k], float))
    valid = np.asarray(result.valid, bool) & np.isfinite(np.asarray(result.mass, float))
    d["valid"] = valid
    return ResidualTable.from_dict(d, recording_name=recording_name)


def _filled_nan(x: np.ndarray) -> np.ndarray:
    ok = np.isfinite(x)
    if ok.all() or not ok.any():
        return np.nan_to_num(x)
    i = np.arange(x.size)
    return np.interp(i, i[ok], x[ok])

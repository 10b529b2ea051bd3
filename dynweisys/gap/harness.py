"""Withheld-effect evaluation of the gap diagnosis.

A run switches one effect (or two) on at a random magnitude that the diagnosis is not told,
weighs the recording, diagnoses the residual table and checks whether the diagnosis names the
effect. "No effect" runs must not be blamed on anything. The harness is written against two
callables so that it can be driven by the real plant and Weigher, or by a fake plant:

``simulate(effects, magnitude, seed) -> recording``
    ``effects`` is a tuple of effect names (empty: no effect), ``magnitude`` a draw in
    ``magnitude_range`` that the callable interprets (the fake plant: RMS payload error [kg];
    :func:`plant_simulator`: position in the registry's parameter ranges, 0…1).
``weigh(recording) -> ResidualTable``
    The estimator with known test payload (what a user has); :func:`plant_weigher` wraps the
    Weigher for :func:`plant_simulator`'s output.

This is the only module of :mod:`dynweisys.gap` that may run the plant (:func:`plant_simulator`
imports :mod:`dynweisys.sim` inside the function); the diagnosis itself never sees the truth
beyond the known payload.

Targets (:data:`TARGETS`): top-1 identification ≥ 90 %, held-out shrink ≥ 50 %, both effects of a
pair among the first two selected ≥ 80 %, no-effect runs blamed on nothing ≥ 90 %.

*Twin runs* (``twins=True``) simulate every run a second time with the same seed and no withheld
effect: the same machine, operator and noise. Their difference is exactly what the withheld
effect added to the payload error (:attr:`BenchmarkRun.injected_kg`), and the held-out corrected
error against the twin's is what the diagnosis's correction left of it
(:attr:`BenchmarkRun.gap_shrink`: the shrink of *the gap*, which the plain ``shrink`` — of the whole
held-out error, noise included — understates). A realistic magnitude may add less than any
diagnosis can see in the noise; ``top1_detectable`` scores the runs whose effect added at least
``detectable_kg``.

Examples
--------
>>> res = run_benchmark(*fake_plant(duration=60.0, n_recordings=3),
...                     effects=["inertia_error"], n_null=1, pairs=(), seed=3)
>>> res.summary()["top1"]
1.0
"""

from __future__ import annotations

import json
import pickle
import time as _time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .diagnose import Diagnosis, diagnose
from .residuals import GRAVITY, ResidualTable
from .signatures import SIGNATURES, grid_columns, signature_columns

__all__ = [
    "PLANT_BACKGROUND",
    "RICH_BASELINE",
    "BENCHMARK_PAIRS",
    "PLANT_PAIRS",
    "TARGETS",
    "synthetic_table",
    "inject",
    "fake_plant",
    "plant_simulator",
    "plant_weigher",
    "BenchmarkRun",
    "BenchmarkResult",
    "run_benchmark",
    "benchmark_tasks",
    "BenchmarkSetupError",
    "replay_benchmark",
    "pool_results",
    "print_pooled",
    "plot_benchmark",
    "benchmark_main",
    "print_benchmark",
    "plant_benchmark_main",
    "background_and_noise",
    "signature_adequacy",
    "print_adequacy",
]

#: Effects on in every plant benchmark run at their defaults (:func:`plant_benchmark_main`): IMU
#: noise, and the seal friction and sensor-line drop every real machine has.
PLANT_BACKGROUND = ("imu_noise", "seal_friction", "line_pressure_drop")

#: Settings of a *rich* baseline fit (:func:`run_benchmark`'s ``baseline_kwargs``): forward
#: selection goes on while a candidate's held-out gain is positive (no significance test, up
#: to eight effects), so the correction takes up as much of the chain's shared gap as any
#: candidate can. On the plant's working cycles the greedy baseline (significance-tested, as a
#: diagnosis) took one effect, the rich one four.
RICH_BASELINE = {"max_effects": 8, "alpha": 1.0, "min_gain": 0.002}

#: Pairs withheld together by :func:`benchmark_main` (the fake plant) and by
#: :func:`plant_benchmark_main` by default.
BENCHMARK_PAIRS = (("seal_friction", "imu_scale"), ("extra_boom_mass", "sensor_time_lag"),
                   ("hose_forces", "inertia_error"))
PLANT_PAIRS = BENCHMARK_PAIRS[:2]

#: Benchmark targets (fractions).
TARGETS = {"top1": 0.90, "shrink": 0.50, "pairs_top2": 0.80, "null_clean": 0.90}


def _synthetic_loader() -> tuple[float, float, float, float]:
    """Reduced-model numbers of the synthetic tables (m_Sum [kg], |r_cogSum| [m], Θ_Sum [kg m²],
    |r_N| [m]), taken from the bundled reference loader's description so that no machine constant
    is written into the code."""
    global _SYNTH
    if _SYNTH is None:
        from ..model import LoaderModel

        lm = LoaderModel()
        rm = lm.reduced_model(0.0, 0.3)
        _SYNTH = (rm.m_sum, rm.l_cog_sum, rm.theta_sum, float(np.linalg.norm(lm.j2_position_k3)))
    return _SYNTH


_SYNTH: tuple[float, float, float, float] | None = None


def _moves(rng, t, low, high, speed_range, hold_range):
    """Piecewise holds and smooth (cosine) moves between random targets [rad]."""
    x = np.empty_like(t)
    cur = rng.uniform(low, high)
    i = 0
    n = t.size
    dt = t[1] - t[0]
    while i < n:
        h = int(rng.uniform(*hold_range) / dt)
        x[i:i + h] = cur
        i += h
        if i >= n:
            break
        tgt = rng.uniform(low, high)
        dur = max(abs(tgt - cur) / rng.uniform(*speed_range), 0.3)
        m = int(dur / dt)
        s = 0.5 - 0.5 * np.cos(np.pi * np.arange(1, m + 1) / m)
        x[i:i + m] = cur + (tgt - cur) * s[:max(0, min(m, n - i))]
        i += m
        cur = tgt
    return x


def synthetic_table(seed: int = 0, n_recordings: int = 3, duration: float = 60.0,
                    rate: float = 100.0, payloads: Sequence[float] = (0.0, 1024.0, 306.0, 1524.0),
                    white_kg: float = 4.0, colored_kg: float = 2.0, colored_tau: float = 0.5
                    ) -> ResidualTable:
    """A plausible residual table of an ideal estimator (no effect) plus noise.

    The loader is the thesis' reduced model (m_Sum, Θ_Sum, eq. A.13) moving its boom and tool
    between random poses; the noise on the payload error is white (``white_kg`` RMS) plus
    AR(1) with time constant ``colored_tau`` (``colored_kg`` RMS) [kg, s].

    Returns
    -------
    ResidualTable
        ``payload_true`` from ``payloads`` (one per recording, cycled), levers of 0.4 m (boom)
        and 0.25 m (bucket, at J2), seal loads from the pressures.
    """
    rng = np.random.default_rng(seed)
    out = []
    for r in range(n_recordings):
        t = np.arange(0.0, duration, 1.0 / rate)
        n = t.size
        m = float(payloads[r % len(payloads)])
        pbm = _moves(rng, t, -0.6, 0.5, (0.15, 0.45), (0.8, 3.0))
        p4 = _moves(rng, t, -0.5, 0.6, (0.2, 0.6), (1.0, 4.0))
        tilt = np.radians(2.0) * np.sin(2 * np.pi * t / rng.uniform(20, 40) + rng.uniform(0, 6))
        dpbm, dp4 = np.gradient(pbm, t), np.gradient(p4, t)
        ddpbm, ddp4 = np.gradient(dpbm, t), np.gradient(dp4, t)
        pg = pbm + tilt
        _M_SUM, _R_COG, _THETA, _R_N = _synthetic_loader()
        D = _R_N * (GRAVITY * np.cos(pg) + _R_N * 0.2 * ddpbm)
        tq1m = _M_SUM * GRAVITY * _R_COG * np.cos(pg + 0.17) + _THETA * ddpbm
        tq2m = 150.0 * GRAVITY * 0.45 * np.cos(pg + p4 + 0.3) + 25.0 * (ddpbm + ddp4)
        a = np.exp(-1.0 / (rate * colored_tau))
        w = rng.normal(0, colored_kg * np.sqrt(1 - a * a), n)
        c = np.empty(n)
        c[0] = rng.normal(0, colored_kg)
        for i in range(1, n):
            c[i] = a * c[i - 1] + w[i]
        noise = rng.normal(0, white_kg, n) + c
        n2 = rng.normal(0, 30.0, n)
        tq2 = tq2m + n2
        tq1 = tq1m + m * D + n2 + D * noise
        v_b = -0.45 * dpbm
        v_u = 0.35 * dp4
        F_b = (tq1 - tq2) / 0.4
        F_u = tq2 / 0.25
        A_a, A_b = 2 * np.pi * 0.04 ** 2, 2 * np.pi * (0.04 ** 2 - 0.025 ** 2)
        pr = {}
        slow = 1.0 + 0.5 * np.sin(2 * np.pi * t / rng.uniform(7, 13) + rng.uniform(0, 6))
        for fn, F, v in (("boom", F_b, v_b), ("bucket", F_u, v_u)):
            p_b = 4e5 * slow + 6e5 * np.clip(-v / 0.1, 0, 1.5)
            pr[f"p_{fn}_a"] = np.clip((F + p_b * A_b) / A_a, 1e5, None)
            pr[f"p_{fn}_b"] = p_b
        d = {
            "time": t, "payload_true": np.full(n, m), "payload_est": m + noise,
            "tq1_meas": tq1, "tq2_meas": tq2, "tq1_model": tq1m, "tq2_model": tq2m,
            "denominator": D, "phi_bm": pbm, "phi_4": p4, "dphi_bm": dpbm, "dphi_4": dp4,
            "ddphi_bm": ddpbm, "ddphi_4": ddp4, "tilt": tilt,
            "stroke_boom": 1.2 - 0.45 * pbm, "stroke_bucket": 1.4 + 0.35 * p4,
            "v_boom": v_b, "v_bucket": v_u,
            "seal_piston_boom": 2.0e-4 * np.abs(pr["p_boom_a"] - pr["p_boom_b"]) * 10,
            "seal_rod_boom": 1.0e-3 * pr["p_boom_b"],
            "seal_piston_bucket": 2.0e-4 * np.abs(pr["p_bucket_a"] - pr["p_bucket_b"]) * 10,
            "seal_rod_bucket": 1.0e-3 * pr["p_bucket_b"],
            "lever_j1_boom": np.full(n, 0.4), "lever_j2_bucket": np.full(n, 0.25),
            "force_boom": F_b, "force_bucket": F_u,
            "s3_ax": GRAVITY * np.sin(pg), "s3_az": GRAVITY * np.cos(pg), "s3_gy": dpbm,
            **pr,
        }
        out.append(ResidualTable.from_dict(d, recording_name=f"synthetic{seed}_{r}"))
    return ResidualTable.concat(out)


def inject(table: ResidualTable, effect: str, coefficients=None, *, params=None,
           magnitude_kg: float | None = None, seed: int = 0, return_coefficients: bool = False):
    """Add an effect's signature with known coefficients to a table (the fake plant).

    Parameters
    ----------
    table : ResidualTable
    effect : str
        Key of :data:`~dynweisys.gap.signatures.SIGNATURES`.
    coefficients : array_like (k,), optional
        Direction (or values) of the coefficients; default a seeded random direction.
    params : dict, optional
        Grid parameters (default: the middle of the signature's grid).
    magnitude_kg : float, optional
        If given, the coefficients are scaled so that the contribution to the payload error has
        this RMS over the valid samples [kg].
    seed : int
    return_coefficients : bool
        Also return the coefficients actually injected.

    Returns
    -------
    ResidualTable (and ndarray (k,) if ``return_coefficients``)
        TQ1_meas raised by the contribution [N m], payload_est by contribution / D [kg].
    """
    sig = SIGNATURES[effect]
    if params is None:
        params = sig.grid[len(sig.grid) // 2]
    X, _ = signature_columns(sig, table, params)
    if coefficients is None:
        coefficients = np.random.default_rng(seed).normal(size=X.shape[1])
    b = np.asarray(coefficients, float).copy()
    c = X @ b
    D = table.denominator
    if magnitude_kg is not None:
        ok = table.valid & np.isfinite(c / D)
        rms = float(np.sqrt(np.mean((c[ok] / D[ok]) ** 2)))
        if rms == 0:
            raise ValueError(f"signature of {effect!r} is zero on this table")
        b *= magnitude_kg / rms
        c = X @ b
    out = replace(table, tq1_meas=table.tq1_meas + c, payload_est=table.payload_est + c / D)
    return (out, b) if return_coefficients else out


def fake_plant(duration: float = 60.0, n_recordings: int = 3, rate: float = 100.0,
               noise_kg: float = 4.0, registry: Iterable[str] | None = None
               ) -> tuple[Callable, Callable]:
    """``(simulate, weigh)`` for the harness from :func:`synthetic_table` and :func:`inject`.

    ``simulate(effects, magnitude, seed)`` injects each effect's signature (random coefficient
    direction and grid parameter, drawn from ``seed``) with an RMS payload contribution of
    ``magnitude`` [kg] and returns the table; ``weigh`` is the identity. Each effect's draws
    come from ``seed`` and its place in the registry, so that a run with fewer of the effects
    on injects the others exactly as before (the harness's runs without a pair member).
    """
    names = list(registry) if registry is not None else list(SIGNATURES)

    def simulate(effects, magnitude, seed):
        rng = np.random.default_rng(seed)
        tb = synthetic_table(seed=int(rng.integers(1 << 31)), n_recordings=n_recordings,
                             duration=duration, rate=rate, white_kg=noise_kg,
                             colored_kg=noise_kg / 2)
        for eff in effects:
            if eff not in names:
                raise KeyError(eff)
            r = np.random.default_rng([seed, names.index(eff)])
            grid = SIGNATURES[eff].grid
            params = grid[int(r.integers(len(grid)))]
            tb = inject(tb, eff, params=params, magnitude_kg=magnitude,
                        seed=int(r.integers(1 << 31)))
        return tb

    def weigh(recording):
        return recording

    return simulate, weigh


def plant_simulator(scenario_factory: Callable | None = None, background: Sequence[str] = (),
                    **plant_kwargs) -> Callable:
    """``simulate(effects, magnitude, seed)`` running the plant (:mod:`dynweisys.sim`).

    ``magnitude`` in [0, 1] places every parameter of the switched-on effects in the
    registry's range (log-uniform parameters on a log scale). An effect that is also in
    ``background`` (always on at its default) is withheld as a *stronger* one: each parameter
    goes from its default toward its stronger end (:attr:`~dynweisys.effects.PlantParameter.severity`),
    so that the draw never lands on the background's own value. Returns ``(Recording,
    GroundTruth)``; the ``weigh`` callable given to :func:`run_benchmark` must build the
    residual table with only the known payload from it.

    Parameters
    ----------
    scenario_factory : callable, optional
        ``scenario_factory(seed) -> Scenario`` or a list of scenarios (e.g. an empty and a
        loaded cycle: with one payload only, payload-proportional and pose-only signatures
        cannot be told apart); default :func:`dynweisys.sim.scenarios.working_cycle`. A list
        gives a list of ``(Recording, GroundTruth)``.
        A list is *one machine* recorded several times: every recording of a call uses the
        plant seed ``seed``, so that the installed sensors' drawn errors (IMU misalignment,
        bias, scale) are the same in all of them (with ``seed + i`` per recording the
        "withheld" misalignment differed between the empty and the loaded recording).
    background : sequence of str
        Effects always on at their default magnitudes (e.g. ``("imu_noise",)``: realistic
        sensor noise under every run; ``"seal_friction"``: a real machine always has it, and the
        Stribeck hump and the asymmetric rod seal act only on top of it); the baseline runs see
        them too, so a run is scored on what it adds.
    **plant_kwargs
        Passed to :class:`dynweisys.sim.plant.Plant`.
    """
    def simulate(effects, magnitude, seed):
        from dynweisys.effects import get_effect
        from dynweisys.sim import scenarios
        from dynweisys.sim.effects import PlantEffects
        from dynweisys.sim.plant import Plant

        u = float(np.clip(magnitude, 0.0, 1.0))
        pe = PlantEffects().enable(*background) if background else PlantEffects()
        for name in effects:
            vals = {}
            for p in get_effect(name).parameters:
                lo, hi = p.low, p.high
                if name in background:   # stronger than the background's default
                    lo, hi = p.default, (p.high if p.severity > 0 else p.low)
                if p.distribution == "loguniform":
                    vals[p.field] = float(np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo))))
                else:
                    vals[p.field] = lo + u * (hi - lo)
            pe = pe.enable(**{name: vals})
        scs = (scenario_factory(seed) if scenario_factory is not None
               else scenarios.working_cycle(seed=seed))
        outs = []
        for i, sc in enumerate(scs if isinstance(scs, list | tuple) else [scs]):
            kw = {"payload": getattr(sc, "payload", None), "terrain": getattr(sc, "terrain", None)}
            kw.update(plant_kwargs)
            # one machine per run: the unit draws the as-built machine and the installed
            # sensors' errors (IMU misalignment, bias, scale), the same for every recording of a
            # run; each recording gets noise of its own
            outs.append(Plant(effects=pe, seed=seed + i, unit=seed, **kw).run(sc))
        return outs if isinstance(scs, list | tuple) else outs[0]

    return simulate


def plant_weigher(weigher=None) -> Callable:
    """``weigh((recording, truth)) -> ResidualTable`` for :func:`plant_simulator` output.

    Runs the Weigher (default :class:`dynweisys.weigher.Weigher` with the nominal machine and
    no calibration record but the IMUs' derivative delay, which
    :func:`~dynweisys.calibration.time_lag.derivative_delay` finds in each recording's own IMU
    channels, as a user's time-lag calibration would, and the pressure sensors' range floor,
    which :class:`~dynweisys.calibration.cavitation.CavitationCalibration` finds in its pressure
    channels) and gives the diagnosis the payload a
    user knows: the test weight while it hangs on the tool (``payload_supported``), 0 for no
    payload, unknown (NaN, not used) while the load rests on the ground.
    """
    def weigh(out):
        from .residuals import from_weigh_result

        if isinstance(out, list):
            return ResidualTable.concat([weigh(o) for o in out])
        rec, truth = out
        w = weigher
        if w is None:
            from dynweisys.calibration.cavitation import CavitationCalibration
            from dynweisys.calibration.time_lag import derivative_delay
            from dynweisys.weigher import Weigher
            cav = CavitationCalibration().fit([rec])
            clip = {"cavitation_pressure": cav.cavitation_pressure_, "pressure_floor": cav.pressure_floor_} \
                if np.isfinite(cav.pressure_floor_) else {}
            w = Weigher(derivative_delay=derivative_delay([rec], default=0.0), **clip)
        res = w.run(rec, angle_sensitivities=True, oil_torques=True)
        m = np.asarray(truth.channels["payload_mass"], float)
        sup = np.asarray(truth.channels.get("payload_supported", np.ones_like(m)), float)
        known = np.where(m == 0, 0.0, np.where(sup > 0.5, m, np.nan))
        return from_weigh_result(res, known, rec)

    return weigh


@dataclass
class BenchmarkRun:
    """One withheld-effect run.

    Attributes
    ----------
    kind : str
        ``"single"``, ``"pair"`` or ``"none"``.
    truth : tuple of str
    magnitude : float
    selected : list of str
    ranking : list of str
    groups : list of list of str
    shrink : float
        1 − RMS_after / RMS_before of the held-out payload error.
    seconds : float
    injected_kg : float
        With twin runs: RMS of the payload error the withheld effect(s) added, against the same
        machine, seed and noise with no withheld effect (low-passed as the diagnosis sees it)
        [kg]; NaN without twins. The harness may know it; the diagnosis never does.
    gap_kg_after : float
        With twin runs: the same RMS after the diagnosis's corrections, held out (its
        out-of-fold prediction subtracted) [kg].
    gap_kg_after_change : float
        With twin and baseline runs: the same after the change correction, the held-out
        prediction less what the selected columns fitted on the baseline runs carry
        (``diagnose(reference=...)``, :attr:`~dynweisys.gap.diagnose.Diagnosis.change_correction`):
        the part of the correction that is the shared background's is not counted as the
        effect's [kg]; NaN otherwise.
    index : int
        Position of the run in its benchmark's task list (:func:`benchmark_tasks`; what
        ``tasks=`` picks); −1 if not known.
    warnings : list of str
        The diagnosis's messages on recordings it could hardly use (``min_usable_share``):
        the added and left figures cover only the samples it used.
    member_kg : list of float
        Pair runs with twins: what each member added on top of the other, RMS [kg], against
        the same run with only the other member on (same machine, seed and noise); empty
        otherwise. A pair whose smaller member adds less than the noise lets any diagnosis see
        cannot be named in full.
    """

    kind: str
    truth: tuple
    magnitude: float
    selected: list
    ranking: list
    groups: list
    shrink: float
    seconds: float
    injected_kg: float = float("nan")
    gap_kg_after: float = float("nan")
    warnings: list = field(default_factory=list)
    member_kg: list = field(default_factory=list)
    gap_kg_after_change: float = float("nan")
    index: int = -1

    def _closed(self, after: float) -> float:
        """1 − after / :attr:`injected_kg` (NaN without twins)."""
        if not (np.isfinite(self.injected_kg) and self.injected_kg > 0):
            return float("nan")
        return 1.0 - after / self.injected_kg

    @property
    def gap_shrink_change(self) -> float:
        """:attr:`gap_shrink` with :attr:`gap_kg_after_change` (NaN without it)."""
        return self._closed(self.gap_kg_after_change)

    @property
    def gap_shrink(self) -> float:
        """1 − gap after / gap before: how much of the gap the withheld effect opened the
        held-out correction closes (NaN without twins). Unlike :attr:`shrink` the noise, the
        same in both twins, does not dilute it."""
        return self._closed(self.gap_kg_after)

    @property
    def top1(self) -> bool:
        """The first selected effect is the (single) truth."""
        return bool(self.selected) and self.selected[0] == self.truth[0]

    @property
    def top1_group(self) -> bool:
        """The truth is the first selected effect or indistinguishable from it."""
        if not self.selected:
            return False
        grp = next((g for g in self.groups if g[0] == self.selected[0]), [self.selected[0]])
        return self.truth[0] in grp

    @property
    def pair_top2(self) -> bool:
        """Both effects of a pair are among the first two selected."""
        return set(self.truth) <= set(self.selected[:2])

    @property
    def clean(self) -> bool:
        """Nothing selected (for no-effect runs)."""
        return not self.selected


@dataclass
class BenchmarkResult:
    """All runs of :func:`run_benchmark` and their scores.

    ``background`` (with two or more baseline runs): :func:`background_and_noise` of the
    baseline runs, before their correction and after it.
    """

    runs: list = field(default_factory=list)
    names: list = field(default_factory=list)
    baseline: list = field(default_factory=list)
    detectable_kg: float = 10.0
    background: list = field(default_factory=list)

    def detectable(self, run: BenchmarkRun) -> bool:
        """The withheld effect added at least :attr:`detectable_kg` RMS to the payload error
        (twin runs only; without twins every run counts); a pair with member figures only
        when each member added that much on top of the other."""
        if run.member_kg:
            return bool(np.all(np.asarray(run.member_kg) >= self.detectable_kg))
        return not np.isfinite(run.injected_kg) or run.injected_kg >= self.detectable_kg

    def summary(self) -> dict[str, float]:
        """Fractions: ``top1``, ``top1_group``, ``shrink`` (median), ``pairs_top2``,
        ``null_clean`` (NaN where no run of that kind); with twin runs also ``gap_shrink``
        (median :attr:`BenchmarkRun.gap_shrink` of the single runs named first) and its
        minimum ``gap_shrink_min`` (with baseline runs also ``gap_shrink_change`` and
        ``gap_shrink_change_min``, :attr:`BenchmarkRun.gap_shrink_change`), and
        ``top1_detectable`` over the single runs whose effect
        added ≥ ``detectable_kg``, their count ``n_detectable``; with member figures
        (:attr:`BenchmarkRun.member_kg`) ``pairs_top2_detectable`` over the pairs each of whose
        members added that much on top of the other, their count ``n_pairs_detectable``."""
        def frac(kind, attr, runs=None):
            rs = [getattr(r, attr) for r in (self.runs if runs is None else runs) if r.kind == kind]
            return float(np.mean(rs)) if rs else np.nan
        sh = [r.shrink for r in self.runs if r.kind == "single"]
        out = {"top1": frac("single", "top1"), "top1_group": frac("single", "top1_group"),
               "shrink": float(np.median(sh)) if sh else np.nan,
               "pairs_top2": frac("pair", "pair_top2"), "null_clean": frac("none", "clean")}
        if any(np.isfinite(r.injected_kg) for r in self.runs):
            named = [r.gap_shrink for r in self.runs if r.kind == "single" and r.top1]
            out["gap_shrink"] = float(np.median(named)) if named else np.nan
            out["gap_shrink_min"] = float(np.min(named)) if named else np.nan
            ch = [r.gap_shrink_change for r in self.runs if r.kind == "single" and r.top1
                  and np.isfinite(r.gap_kg_after_change)]
            if ch:
                out["gap_shrink_change"] = float(np.median(ch))
                out["gap_shrink_change_min"] = float(np.min(ch))
            det = [r for r in self.runs if r.kind == "single" and self.detectable(r)]
            out["top1_detectable"] = frac("single", "top1", det)
            out["n_detectable"] = float(len(det))
        pairs = [r for r in self.runs if r.kind == "pair" and r.member_kg]
        if pairs:
            det = [r for r in pairs if self.detectable(r)]
            out["pairs_top2_detectable"] = frac("pair", "pair_top2", det)
            out["n_pairs_detectable"] = float(len(det))
        return out

    def confusion(self) -> tuple[list[str], np.ndarray]:
        """Confusion matrix of single and no-effect runs: truth (rows) × first selected
        (columns), over the benchmarked names, any other effect a run selected first (its row
        is empty; it was mapped to ``"none"`` before, which read as "nothing named"), and
        ``"none"``."""
        others = sorted({r.selected[0] for r in self.runs if r.kind != "pair" and r.selected}
                        - set(self.names))
        labels = list(self.names) + others + ["none"]
        idx = {k: i for i, k in enumerate(labels)}
        M = np.zeros((len(labels), len(labels)), int)
        for r in self.runs:
            if r.kind == "pair":
                continue
            t = r.truth[0] if r.truth else "none"
            p = r.selected[0] if r.selected else "none"
            M[idx[t], idx[p]] += 1
        return labels, M


_POOL_TASK: Callable | None = None


def _pool_task(i):
    return _POOL_TASK(i)


def _map(fn: Callable, n: int, jobs: int) -> list:
    """``[fn(i) for i in range(n)]``, in ``jobs`` forked processes when > 1 (the callables are
    closures: a forked worker inherits them; results come back pickled)."""
    global _POOL_TASK
    if jobs <= 1 or n <= 1:
        return [fn(i) for i in range(n)]
    import multiprocessing as mp

    _POOL_TASK = fn
    try:
        with mp.get_context("fork").Pool(min(jobs, n)) as pool:
            return pool.map(_pool_task, range(n), chunksize=1)
    finally:
        _POOL_TASK = None


def _as_table(t: ResidualTable | Sequence[ResidualTable]) -> ResidualTable:
    """One table from a run's table or its list of recordings' tables."""
    return ResidualTable.concat(list(t)) if isinstance(t, list | tuple) else t


def _twin_gap(d: Diagnosis, twin: ResidualTable | Sequence[ResidualTable],
              lowpass_hz: float | None, min_denominator: float = 1.0,
              corrected: str | Sequence[str] = "e_corrected") -> tuple[float, ...]:
    """RMS of the payload error a withheld effect added, before and after the diagnosis's
    held-out correction [kg]: ``d``'s error and its twin's (same seed, no withheld effect), both
    low-passed as the diagnosis fitted (on the samples usable in both), less the held-out
    prediction for the corrected figure; NaN if the tables do not line up.

    The twin's own usability counts too (valid, |D| > ``min_denominator``): the effect moves
    the poses and accelerations, so a sample usable in the run can have a denominator near
    zero in its twin. On a withheld IMU delay over the diagnosis protocol one such twin sample
    (e = 2.5e5 kg), spread by the low-pass, made the gap 653 kg RMS instead of 36 kg.
    The run's error is low-passed again on the same joint samples, not taken as the diagnosis
    low-passed it on its own: on seed 15's oil mass two samples of a bump that the run could use
    and its twin could not (e = −253 and −347 kg; |D| 6.2 and 6.1 in the run, 5.4 and 5.7 in
    the twin, just below the weigher's threshold of ≈ 5.8) entered only the run's low-pass and
    made the gap added 2.86 kg and left 1.49 kg instead of 2.55 and 0.68.
    ``corrected`` names the corrected error of ``d.series``, or several (``e_corrected_change``:
    the change correction's): one RMS after each, from one pass over the twin.
    """
    from .diagnose import _lowpass_masked, _usable
    from .residuals import stage_residuals

    names = (corrected,) if isinstance(corrected, str) else tuple(corrected)
    b = _as_table(twin)
    rows = np.asarray(d.settings["usable_index"], int)
    if len(b) != len(d.series["e_fit"]) or rows.size == 0:
        return (float("nan"),) * (1 + len(names))
    mask = np.zeros(len(b), bool)
    mask[rows] = True
    eb = stage_residuals(b)["e"]
    ok = mask & _usable(b, eb, min_denominator)
    ea = np.asarray(d.series["e"], float)
    if lowpass_hz is not None:
        eb = _lowpass_masked(b, np.where(ok, eb, 0.0), ok, lowpass_hz)
        ea = _lowpass_masked(b, np.where(ok, ea, 0.0), ok, lowpass_hz)
    sel = rows[ok[rows]]
    added = ea[sel] - eb[sel]
    def rms(x):
        return float(np.sqrt(np.mean(x ** 2)))
    fit = d.series["e_fit"][sel]   # what the diagnosis fitted; less e_corrected: its prediction
    return (rms(added), *(rms(added - (fit - d.series[k][sel])) for k in names))


class BenchmarkSetupError(ValueError):
    """A benchmark that cannot start as asked (a task index out of range, a folder that holds
    another benchmark's runs, settings that cannot be saved): raised before anything is
    simulated."""


def benchmark_tasks(effects: Iterable[str] | None = None, runs_per_effect: int = 1,
                    pairs: Sequence[tuple[str, str]] = (), n_null: int = 5) -> list[tuple[str, tuple]]:
    """The runs of a :func:`run_benchmark` in their order, ``(kind, truth)``: ``runs_per_effect``
    single runs of each effect (in the order given; default every signature), the pairs, then
    ``n_null`` no-effect runs. Run ``i`` takes the ``i``-th magnitude and seed drawn from the
    benchmark's ``seed``, so ``tasks=[i]`` simulates the same run as the full benchmark."""
    names = list(effects) if effects is not None else list(SIGNATURES)
    tasks = [("single", (e,)) for e in names for _ in range(runs_per_effect)]
    tasks += [("pair", tuple(p)) for p in pairs]
    return tasks + [("none", ())] * n_null


def _picks(tasks: Iterable[int] | None, n: int) -> list[int]:
    if tasks is None:
        return list(range(n))
    picks = sorted({int(i) for i in tasks})
    bad = [i for i in picks if not 0 <= i < n]
    if bad:
        raise BenchmarkSetupError(f"tasks: no run {', '.join(map(str, bad))} in a benchmark of {n} runs (0…{n - 1})")
    return picks


def run_benchmark(simulate: Callable, weigh: Callable, *, effects: Iterable[str] | None = None,
                  runs_per_effect: int = 1, pairs: Sequence[tuple[str, str]] = (),
                  n_null: int = 5, magnitude_range: tuple[float, float] = (10.0, 25.0),
                  capacity: float = 2000.0, seed: int = 0, diagnose_kwargs: dict | None = None,
                  baseline_runs: int = 0, twins: bool = False, detectable_kg: float = 10.0,
                  jobs: int = 1, save_dir: str | Path | None = None,
                  baseline_kwargs: dict | None = None, tasks: Iterable[int] | None = None,
                  resume: bool = False) -> BenchmarkResult:
    """Withheld-effect benchmark of the diagnosis.

    Parameters
    ----------
    simulate : callable
        ``simulate(effects: tuple[str, ...], magnitude, seed) -> recording``.
    weigh : callable
        ``weigh(recording) -> ResidualTable`` (or a list of them).
    effects : iterable of str, optional
        Effects to withhold one at a time (default all signatures).
    runs_per_effect : int
    pairs : sequence of (str, str)
        Pairs switched on together.
    n_null : int
        Runs with no effect.
    magnitude_range : (float, float)
        Range of the magnitude draw (uniform), in the unit ``simulate`` interprets.
    capacity : float
        [kg].
    seed : int
    diagnose_kwargs : dict, optional
        Passed to :func:`~dynweisys.gap.diagnose.diagnose`.
    baseline_runs : int
        If > 0, that many no-effect runs (own seeds) are diagnosed first and their correction
        is applied to every later table before it is diagnosed: the plant-plus-estimator chain
        has a gap of its own even with every effect off (e.g. a lag of the position observer),
        which a real machine's calibration would have removed. The withheld effect is then
        what is left on top. The baseline is fitted without the payload-transfer gate
        (``diagnose(transfer_gate=False)``): it is meant to absorb whatever structure every run
        shares, not to name it; with the gate the plant's baselines lost their second term
        and the runs after them were diagnosed worse.
    baseline_kwargs : dict, optional
        Diagnose settings of the baseline fit only, on top of ``diagnose_kwargs`` (e.g.
        ``{"max_effects": 8, "alpha": 1.0, "min_gain": 0.002}``: a richer correction that
        absorbs more of the shared gap; it is fitted on the baseline runs alone, so it cannot
        take up a withheld effect).
    twins : bool
        Also simulate every single and pair run with no withheld effect (same seed: the same
        machine, noise and operator) and record the payload error the effect added
        (:attr:`BenchmarkRun.injected_kg`): a realistic magnitude may move the payload by less
        than the noise lets any diagnosis see. A pair is also simulated without each of its
        members (:attr:`BenchmarkRun.member_kg`: what each adds on top of the other).
    detectable_kg : float
        Injected RMS [kg] from which a run counts as detectable (summary
        ``top1_detectable``).
    jobs : int
        Runs simulated and diagnosed in parallel (forked processes).
    save_dir : str or Path, optional
        Keep every run's residual tables (before the baseline correction) in this folder, with
        an ``index.json`` of the runs: :func:`replay_benchmark` re-diagnoses them with other
        settings in minutes instead of re-simulating for an hour. The tables are pickles: read
        only folders you wrote yourself.
    tasks : iterable of int, optional
        Simulate only these runs of the benchmark (positions in :func:`benchmark_tasks`), with
        the same draws as the full benchmark: e.g. the runs of one effect again after a change
        of the plant, or a long benchmark split over machines (each simulates some of the runs
        into a folder of its own; their run files copied into one folder replay together, the
        index being the same). The result holds those runs.
    resume : bool
        With ``save_dir``: continue a benchmark that was cut off. The folder's index must be
        this benchmark's (same runs, draws and settings; :class:`BenchmarkSetupError`
        otherwise, before anything is simulated or written); the runs (and baseline runs)
        whose tables it holds are loaded instead of simulated, and scored like the others.
        Each table is written to a temporary file and renamed when complete, so a run cut off
        while being saved is simulated again, never read half-written.

    Returns
    -------
    BenchmarkResult
        ``baseline`` holds the baseline correction's effects (empty without baseline runs).

    Raises
    ------
    BenchmarkSetupError
        Before anything is simulated: a task index out of range, ``resume`` without
        ``save_dir`` or on a folder of another benchmark, ``diagnose_kwargs`` that cannot be
        saved.
    """
    names = list(effects) if effects is not None else list(SIGNATURES)
    rng = np.random.default_rng(seed)
    plan = benchmark_tasks(names, runs_per_effect, pairs, n_null)
    draws = [(float(rng.uniform(*magnitude_range)), int(rng.integers(1 << 31))) for _ in plan]
    picks = _picks(tasks, len(plan))
    res = BenchmarkResult(names=sorted(set(names) | {e for p in pairs for e in p}),
                          detectable_kg=detectable_kg)
    dkw = dict(diagnose_kwargs or {})
    save = Path(save_dir) if save_dir is not None else None
    if resume and save is None:
        raise BenchmarkSetupError("resume needs save_dir: the folder of the benchmark to continue")
    if save is not None:
        try:
            index = json.dumps({
                "tasks": [[k, list(t)] for k, t in plan], "draws": [list(d) for d in draws],
                "names": res.names, "capacity": capacity, "seed": seed, "detectable_kg": detectable_kg,
                "baseline_runs": baseline_runs, "diagnose_kwargs": dkw,
                "baseline_kwargs": dict(baseline_kwargs or {})}, indent=1)
        except TypeError as exc:   # before anything is simulated
            raise BenchmarkSetupError("save_dir: diagnose_kwargs must be plain values (names, numbers, "
                                      f"lists) to be replayed: {exc}") from None
        if resume and (save / _INDEX).is_file():
            old, new = json.loads((save / _INDEX).read_text()), json.loads(index)
            if old != new:
                diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
                raise BenchmarkSetupError(f"resume: {save} holds another benchmark (its {', '.join(diff)} "
                                          "differ); give the same effects, seed and settings, or another folder")
        save.mkdir(parents=True, exist_ok=True)
        (save / _INDEX).write_text(index)

    def kept(name):
        """The tables a resumed folder holds under ``name``; None if none, or if the file is
        cut short (written before the writes went through a temporary file): simulated again."""
        if not (resume and (save / name).is_file()):
            return None
        try:
            return _load(save / name)
        except (EOFError, pickle.UnpicklingError):
            return None

    base_corr = reference = None
    if baseline_runs > 0:
        bt = kept("baseline.pkl")
        if bt is None or len(bt) != baseline_runs:
            bt = _map(lambda i: weigh(simulate((), float(np.mean(magnitude_range)), 10_000 + i)),
                      baseline_runs, jobs)
            if save is not None:
                _dump(save / "baseline.pkl", bt)
        base_corr, reference = _baseline(bt, capacity, seed, {**dkw, **(baseline_kwargs or {})}, res)

    def one(k):
        i = picks[k]
        (kind, truth), (mag, s) = plan[i], draws[i]
        t0 = _time.perf_counter()
        variants = [truth]           # the run, its twin, a pair without each member (its share)
        if twins and truth:
            variants.append(())
            if len(truth) > 1:
                variants += [tuple(e for e in truth if e != m) for m in truth]
        tables = kept(f"run{i:03d}.pkl")
        if tables is not None:     # kept without the twins: simulated again; with them, unused
            tables = tables[:len(variants)] if len(tables) >= len(variants) else None
        if tables is None:
            tables = [weigh(simulate(v, mag, s)) for v in variants]
            if save is not None:
                _dump(save / f"run{i:03d}.pkl", tables)
        return _score(kind, truth, mag, s, tables, base_corr, capacity, dkw, t0, reference, index=i)
    res.runs = _map(one, len(picks), jobs)
    return res


_INDEX = "index.json"


def _dump(path: Path, obj) -> None:
    """Pickle ``obj`` to ``path`` through a temporary file renamed when complete (a run cut off
    while it is written leaves no half-written table for ``resume`` to read)."""
    import os

    tmp = path.with_name(path.name + ".part")
    with open(tmp, "wb") as fh:
        pickle.dump(obj, fh, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)


def _load(path: Path):
    with open(path, "rb") as fh:
        return pickle.load(fh)


def background_and_noise(tables: Sequence[ResidualTable], lowpass_hz: float | None = None,
                         min_denominator: float = 1.0) -> list[dict]:
    """Split the payload error of repeated runs into what they share and what they do not.

    The runs must be the same recordings of the same machine and operator with other noise
    (the benchmark's baseline runs: one scenario, other plant seeds), sample for sample. Their
    mean is the *shared background*, the chain's own deterministic gap (the same in every run,
    so a diagnosis has to explain it or be misled by it); the deviations from the mean are the
    *noise* (sensor noise through the estimator). Both as RMS over the samples every run can
    use, low-passed as the diagnosis sees them (zero phase, per recording).

    Parameters
    ----------
    tables : sequence of ResidualTable
        Two or more runs (each the concatenation of the same recordings).
    lowpass_hz : float or None
        Low-pass of the payload error before the split (as ``diagnose(lowpass_hz=...)``) [Hz].
    min_denominator : float
        As :func:`~dynweisys.gap.diagnose.diagnose` [N m/kg].

    Returns
    -------
    list of dict
        Per recording: ``recording_id``, ``recording`` (name of the first run's), ``payload_kg``,
        ``background_kg`` (RMS of the mean, its noise share 1/n removed), ``noise_kg`` (RMS
        of one run's deviation, n/(n − 1) corrected), ``n_samples``. Empty if the runs do not
        line up (other lengths or sample times) or fewer than two are given.
    """
    from .diagnose import _lowpass_masked, _usable
    from .residuals import stage_residuals

    tabs = list(tables)
    if len(tabs) < 2 or any(len(t) != len(tabs[0]) or not np.allclose(t.time, tabs[0].time)
                            or not np.array_equal(t.recording_id, tabs[0].recording_id)
                            for t in tabs[1:]):
        return []
    es = [stage_residuals(t)["e"] for t in tabs]
    ok = np.logical_and.reduce([_usable(t, e, min_denominator) for t, e in zip(tabs, es, strict=True)])
    if lowpass_hz is not None:
        es = [_lowpass_masked(t, np.where(ok, e, 0.0), ok, lowpass_hz) for t, e in zip(tabs, es, strict=True)]
    E = np.vstack([np.where(ok, e, 0.0) for e in es])
    n = len(tabs)
    mean = E.mean(axis=0)
    dev = E - mean
    out = []
    t0 = tabs[0]
    for r in np.unique(t0.recording_id):
        sel = ok & (t0.recording_id == r)
        if not sel.any():
            continue
        noise_ms = float(np.mean(dev[:, sel] ** 2)) * n / (n - 1)
        bg_ms = max(0.0, float(np.mean(mean[sel] ** 2)) - noise_ms / n)
        out.append({"recording_id": int(r),
                    "recording": t0.recording_names[int(r)] if int(r) < len(t0.recording_names) else str(r),
                    "payload_kg": float(np.nanmedian(t0.payload_true[sel])),
                    "background_kg": float(np.sqrt(bg_ms)), "noise_kg": float(np.sqrt(noise_ms)),
                    "n_samples": int(sel.sum())})
    return out


def _baseline(tables, capacity: float, seed: int, dkw: dict, res: BenchmarkResult):
    """The baseline correction of :func:`run_benchmark` (fitted without the transfer gate)
    and the baseline runs' tables after it (every run's reference), and the split of the
    baseline runs into shared background and noise before and after it
    (:attr:`BenchmarkResult.background`)."""
    d0 = diagnose(tables, capacity, seed=seed, **{"transfer_gate": False, **dkw})
    res.baseline = list(d0.selected)
    lp, md = dkw.get("lowpass_hz"), dkw.get("min_denominator", 1.0)
    before = background_and_noise(tables, lp, md)
    corrected = [d0.correction.apply(t) for t in tables]
    after = background_and_noise(corrected, lp, md)
    after = {a["recording_id"]: a for a in after}
    nan = {"background_kg": float("nan"), "noise_kg": float("nan")}
    res.background = [{**b, "background_after_kg": after.get(b["recording_id"], nan)["background_kg"],
                       "noise_after_kg": after.get(b["recording_id"], nan)["noise_kg"]} for b in before]
    return d0.correction, corrected


def _score(kind, truth, mag, s, tables, base_corr, capacity, dkw, t0, reference=None,
           index: int = -1) -> BenchmarkRun:
    """Diagnose one run's first table (after the baseline correction; the baseline runs'
    tables after it are its ``reference``) and score it; a second table is its twin, further
    ones the run without each member of its truth, in order."""
    if base_corr is not None and base_corr.terms:
        tables = [[base_corr.apply(t) for t in tb] if isinstance(tb, list | tuple)
                  else base_corr.apply(tb) for tb in tables]
    d: Diagnosis = diagnose(tables[0], capacity, seed=s % 1000, reference=reference, **dkw)
    last = d.shrink[-1]
    shrink = 1.0 - last["rms_kg"] / d.shrink[0]["rms_kg"] if d.shrink[0]["rms_kg"] else 0.0
    lp, md = dkw.get("lowpass_hz"), dkw.get("min_denominator", 1.0)
    corrected = ("e_corrected",) + (("e_corrected_change",) if "e_corrected_change" in d.series else ())
    gap = (_twin_gap(d, tables[1], lp, md, corrected) if len(tables) > 1
           else (float("nan"),) * (1 + len(corrected)))
    gap_change = gap[2] if len(gap) > 2 else float("nan")
    members = []            # a pair's runs without each member: what that member added
    if len(truth) > 1 and len(tables) >= 2 + len(truth):
        members = [_twin_gap(d, t, lp, md)[0] for t in tables[2:2 + len(truth)]]
    return BenchmarkRun(kind, tuple(truth), mag, list(d.selected), d.top,
                        [list(g) for g in d.collinear_groups], float(shrink),
                        _time.perf_counter() - t0, *gap[:2],
                        warnings=[m for m in d.messages if m.startswith("Recording ")],
                        member_kg=members, gap_kg_after_change=gap_change, index=index)


def _read_index(save_dir: str | Path) -> tuple[Path, dict]:
    """The folder and the index :func:`run_benchmark` wrote there (FileNotFoundError if none)."""
    save = Path(save_dir)
    if not (save / _INDEX).is_file():
        raise FileNotFoundError(f"{save} holds no {_INDEX}: not a folder run_benchmark(save_dir=...) wrote")
    return save, json.loads((save / _INDEX).read_text())


def replay_benchmark(save_dir: str | Path, *, diagnose_kwargs: dict | None = None,
                     baseline_kwargs: dict | None = None, jobs: int = 1,
                     tasks: Iterable[int] | None = None) -> BenchmarkResult:
    """Re-diagnose the runs :func:`run_benchmark` kept in ``save_dir`` (its ``save_dir``).

    The same draws, tables, twins and scores as the run that wrote them; the baseline correction
    is fitted again. ``diagnose_kwargs`` updates the saved ones (e.g. ``{"block_s": 10.0}``), so
    a change of the diagnosis can be scored on an hour of plant runs in minutes;
    ``baseline_kwargs`` likewise updates the baseline fit's own settings; ``tasks`` scores only
    those runs (positions in the index; e.g. those a ``run_benchmark(tasks=...)`` kept).

    Raises
    ------
    FileNotFoundError
        ``save_dir`` holds no ``index.json`` or misses a run's tables.
    BenchmarkSetupError
        A task index out of range.
    """
    save, idx = _read_index(save_dir)
    picks = _picks(tasks, len(idx["tasks"]))
    missing = [f"run{i:03d}.pkl" for i in picks if not (save / f"run{i:03d}.pkl").is_file()]
    if idx["baseline_runs"] > 0 and not (save / "baseline.pkl").is_file():
        missing.insert(0, "baseline.pkl")
    if missing:
        raise FileNotFoundError(f"{save} misses {', '.join(missing[:5])}"
                                + (" …" if len(missing) > 5 else "") + " (an interrupted run? resume=True, "
                                "dynweisys benchmark --resume, simulates only what is missing; tasks= scores "
                                "the runs there are)")
    dkw = {**idx["diagnose_kwargs"], **(diagnose_kwargs or {})}
    res = BenchmarkResult(names=list(idx["names"]), detectable_kg=float(idx["detectable_kg"]))
    bkw = {**dkw, **idx.get("baseline_kwargs", {}), **(baseline_kwargs or {})}
    base_corr, reference = (_baseline(_load(save / "baseline.pkl"), idx["capacity"], idx["seed"], bkw, res)
                            if idx["baseline_runs"] > 0 else (None, None))

    def one(k):
        i = picks[k]
        (kind, truth), (mag, s) = idx["tasks"][i], idx["draws"][i]
        return _score(kind, tuple(truth), float(mag), int(s), _load(save / f"run{i:03d}.pkl"),
                      base_corr, idx["capacity"], dkw, _time.perf_counter(), reference, index=i)
    res.runs = _map(one, len(picks), jobs)
    return res


def pool_results(results: Sequence[BenchmarkResult]) -> BenchmarkResult:
    """One :class:`BenchmarkResult` of the runs of several (e.g. the replays of benchmarks kept
    with other seeds): the scores of a single seed rest on six to twenty single runs, so one
    run more or less moves top-1 by 0.05–0.17; pooled, the same summary counts every run once.

    Each run keeps the score its own benchmark gave it (its own baseline correction); the
    names and baseline effects are the union, the baseline runs' background splits are listed
    one after the other.

    Raises
    ------
    ValueError
        No results, or results with different :attr:`BenchmarkResult.detectable_kg`.
    """
    results = list(results)
    if not results:
        raise ValueError("pool_results needs at least one BenchmarkResult")
    det = {float(r.detectable_kg) for r in results}
    if len(det) > 1:
        raise ValueError(f"cannot pool benchmarks with different detectable_kg: {sorted(det)}")
    return BenchmarkResult(runs=[run for r in results for run in r.runs],
                           names=sorted({n for r in results for n in r.names}),
                           baseline=sorted({b for r in results for b in r.baseline}),
                           detectable_kg=det.pop(),
                           background=[b for r in results for b in r.background])


def print_pooled(results: Sequence[BenchmarkResult], labels: Sequence[str],
                 seconds: float | None = None, print_fn: Callable = print) -> dict[str, float]:
    """One line per benchmark (its summary), then the pooled scores and confusion cells
    (:func:`pool_results`, :func:`print_benchmark` without the run list); returns the pooled
    summary."""
    print_fn(f"{'benchmark':<28} {'runs':>4} {'top1':>5} {'group':>5} {'detect (n)':>11} "
             f"{'gap shrink (min)':>17} {'pairs':>5} {'null':>5}")
    for lab, r in zip(labels, results, strict=True):
        s = r.summary()
        det = (f"{s['top1_detectable']:.2f} ({s['n_detectable']:.0f})" if "top1_detectable" in s else "-")
        gs = (f"{s['gap_shrink']:.2f} ({s['gap_shrink_min']:.2f})" if "gap_shrink" in s else "-")
        print_fn(f"{str(lab)[-28:]:<28} {len(r.runs):4d} {s['top1']:5.2f} {s['top1_group']:5.2f} "
                 f"{det:>11} {gs:>17} {s['pairs_top2']:5.2f} {s['null_clean']:5.2f}")
    print_fn(f"pooled over {len(results)} benchmarks:")
    return print_benchmark(pool_results(results), seconds, print_fn, runs=False)


def plot_benchmark(res: BenchmarkResult, path: str | Path, title: str = "Withheld-effect benchmark"):
    """A figure of a :class:`BenchmarkResult` (PNG at ``path``): the confusion matrix of the
    single and no-effect runs (truth × first named, counts), and each single run's payload
    error added by its withheld effect against what its held-out correction left, marked by
    whether the effect was named first, only within its reported group, or missed (twin runs;
    the detectable bar as a line).

    Returns
    -------
    ndarray
        The confusion counts drawn (:meth:`BenchmarkResult.confusion`, rows and columns with
        no run left out), for checking.
    """
    from .report import _plt, _save

    plt = _plt()
    labels, M = res.confusion()
    keep_r = np.flatnonzero(M.sum(axis=1))
    keep_c = np.flatnonzero(M.sum(axis=0))
    Mk = M[np.ix_(keep_r, keep_c)]
    singles = [r for r in res.runs if r.kind == "single" and np.isfinite(r.injected_kg)]
    fig, axes = plt.subplots(1, 2 if singles else 1, figsize=(13 if singles else 7, 5.5),
                             gridspec_kw={"width_ratios": [3, 2]} if singles else None, squeeze=False)
    a1 = axes[0, 0]
    if Mk.size == 0:
        a1.text(0.5, 0.5, "no single or no-effect runs", ha="center", va="center",
                transform=a1.transAxes)
    else:
        a1.imshow(np.where(Mk > 0, Mk, np.nan), cmap="Blues", vmin=0, vmax=max(1, Mk.max()),
                  aspect="auto")
    for i, j in zip(*np.nonzero(Mk), strict=True):
        a1.text(j, i, str(Mk[i, j]), ha="center", va="center", fontsize=8,
                color="C3" if labels[keep_r[i]] != labels[keep_c[j]] else "k")
    a1.set_yticks(range(len(keep_r)), [labels[i] for i in keep_r], fontsize=7)
    a1.set_xticks(range(len(keep_c)), [labels[j] for j in keep_c], fontsize=7, rotation=40, ha="right")
    a1.set_ylabel("withheld")
    a1.set_xlabel("named first")
    s = res.summary()
    a1.set_title(f"{title}: top-1 {s['top1']:.2f}"
                 + (f", detectable {s['top1_detectable']:.2f} ({s['n_detectable']:.0f})"
                    if "top1_detectable" in s else "") + f", no-effect clean {s['null_clean']:.2f}",
                 fontsize=9)
    if singles:
        a2 = axes[0, 1]
        for lab, col, pick in (("named first", "C2", lambda r: r.top1),
                               ("within group", "C1", lambda r: r.top1_group and not r.top1),
                               ("missed", "C3", lambda r: not r.top1_group)):
            rs = [r for r in singles if pick(r)]
            if rs:
                a2.scatter([r.injected_kg for r in rs], [r.gap_kg_after for r in rs], c=col,
                           label=f"{lab} ({len(rs)})", s=22)
        hi = max(r.injected_kg for r in singles) * 1.2
        a2.plot([0, hi], [0, hi], color="0.6", lw=0.8, label="nothing closed")
        a2.axvline(res.detectable_kg, color="0.3", ls=":", lw=0.8, label="detectable bar")
        a2.set_xlabel("payload error the effect added, RMS [kg]")
        a2.set_ylabel("left after the held-out correction [kg]")
        a2.set_title("How far each single run's gap closed", fontsize=9)
        a2.legend(fontsize=7)
    _save(fig, path)
    return Mk


def signature_adequacy(save_dir: str | Path, *, candidates: Iterable[str] | None = None,
                       jobs: int = 1) -> list[dict]:
    """How well each signature explains what each withheld effect added, on the saved runs.

    For every single-effect run that :func:`run_benchmark` kept with its twin (``save_dir``),
    the error the effect added, d = e(run) − e(twin) (low-passed as the diagnosis sees it, over
    the samples usable in both), is fitted by each candidate's columns on all those samples
    (the best grid value), and the in-sample R² is reported. It uses the twin, the ground truth
    of the benchmark, so it is a tool for the signatures' authors, not part of the diagnosis:

    - the effect's own R² well below 1: its signature misses how the plant's effect shows
      (on the diagnosis protocol, seed 3, before December 20 the IMU scale error's own
      signature explained 0.45 of it, the IMU bias columns 0.78);
    - another candidate's R² near the own one: the two cannot be told apart on these recordings,
      whatever the fit (the diagnosis should report them as a group).

    Parameters
    ----------
    save_dir : path
        A folder :func:`run_benchmark` (``save_dir=``) wrote, with twins.
    candidates : iterable of str, optional
        Signatures to fit (default the saved diagnosis's candidates, else the registry's).
    jobs : int
        Forked processes.

    Returns
    -------
    list of dict
        Per single run: ``truth``, ``magnitude`` (draw), ``added_kg`` (RMS of d), ``r2`` (dict
        candidate → R²), ``own_r2`` (NaN if the truth is not a candidate), ``best_other`` and
        ``best_other_r2``. Runs without a twin or without usable samples are left out.

    Raises
    ------
    FileNotFoundError
        ``save_dir`` holds no ``index.json`` or misses a run's tables.
    """
    from .diagnose import _lowpass_masked, _usable
    from .residuals import stage_residuals

    save, idx = _read_index(save_dir)
    dkw = idx["diagnose_kwargs"]
    lp, md = dkw.get("lowpass_hz"), float(dkw.get("min_denominator", 1.0))
    names = list(candidates) if candidates is not None else list(dkw.get("candidates") or SIGNATURES)
    unknown = [n for n in names if n not in SIGNATURES]
    if unknown:
        raise KeyError(f"signature_adequacy: unknown candidates {unknown}")
    todo = [i for i, (kind, _) in enumerate(idx["tasks"]) if kind == "single"]
    missing = [f"run{i:03d}.pkl" for i in todo if not (save / f"run{i:03d}.pkl").is_file()]
    if missing:
        raise FileNotFoundError(f"{save} misses {', '.join(missing[:5])}" + (" …" if len(missing) > 5 else ""))

    def one(k):
        i = todo[k]
        tables = _load(save / f"run{i:03d}.pkl")
        if len(tables) < 2:
            return None
        a, b = _as_table(tables[0]), _as_table(tables[1])
        if len(a) != len(b):
            return None
        ea, eb = stage_residuals(a)["e"], stage_residuals(b)["e"]
        ok = _usable(a, ea, md) & _usable(b, eb, md)
        if ok.sum() < 10:
            return None

        def low(x, tb):
            x = np.where(ok if x.ndim == 1 else ok[:, None], x, 0.0)
            return _lowpass_masked(tb, x, ok, lp) if lp is not None else x
        d = (low(ea, a) - low(eb, b))[ok]
        ss = float(np.sum(d ** 2))
        r2 = {}
        for name in names:
            best = -np.inf
            for _, X, _ in grid_columns(SIGNATURES[name], a):
                with np.errstate(divide="ignore", invalid="ignore"):
                    Z = low(np.nan_to_num(X / a.denominator[:, None]), a)[ok]
                if not np.any(Z):
                    continue
                coef, *_ = np.linalg.lstsq(Z, d, rcond=None)
                best = max(best, 1.0 - float(np.sum((d - Z @ coef) ** 2)) / ss if ss > 0 else 0.0)
            r2[name] = best if np.isfinite(best) else 0.0
        truth = idx["tasks"][i][1][0]
        others = {n: v for n, v in r2.items() if n != truth}
        bo = max(others, key=others.get) if others else ""
        return {"truth": truth, "magnitude": float(idx["draws"][i][0]),
                "added_kg": float(np.sqrt(np.mean(d ** 2))), "r2": r2,
                "own_r2": r2.get(truth, float("nan")), "best_other": bo,
                "best_other_r2": others.get(bo, float("nan"))}

    return [r for r in _map(one, len(todo), jobs) if r is not None]


def print_adequacy(rows: Sequence[dict], print_fn: Callable = print) -> None:
    """Print :func:`signature_adequacy` as a table, one withheld effect a line."""
    print_fn("signature adequacy (R² of the error each withheld effect added, from its twin, "
             "fitted in-sample):")
    print_fn(f"  {'withheld effect':<24} {'added kg':>8} {'own R²':>7}  best other (R²)")
    for r in rows:
        print_fn(f"  {r['truth']:<24} {r['added_kg']:8.1f} {r['own_r2']:7.2f}  "
                 f"{r['best_other']} ({r['best_other_r2']:.2f})")


def benchmark_main(simulate: Callable | None = None, weigh: Callable | None = None, *,
                   effects: Iterable[str] | None = None, runs_per_effect: int = 2,
                   pairs: Sequence[tuple[str, str]] = BENCHMARK_PAIRS,
                   n_null: int = 10, seed: int = 0, print_fn: Callable = print,
                   **kwargs) -> dict[str, float]:
    """Run the benchmark and print the scores against :data:`TARGETS`.

    Without ``simulate``/``weigh`` the fake plant (:func:`fake_plant`) is used. Returns the
    summary dict.
    """
    if simulate is None or weigh is None:
        simulate, weigh = fake_plant()
    t0 = _time.perf_counter()
    res = run_benchmark(simulate, weigh, effects=effects, runs_per_effect=runs_per_effect,
                        pairs=pairs, n_null=n_null, seed=seed, **kwargs)
    return print_benchmark(res, _time.perf_counter() - t0, print_fn)


def print_benchmark(res: BenchmarkResult, seconds: float | None = None,
                    print_fn: Callable = print, runs: bool = True) -> dict[str, float]:
    """Print a :class:`BenchmarkResult` (scores against :data:`TARGETS`, the runs and the
    baseline runs' background unless ``runs`` is false, the confusion cells) as
    :func:`benchmark_main` does; returns its summary."""
    s = res.summary()
    print_fn(f"{len(res.runs)} runs" + (f" in {seconds:.0f} s" if seconds is not None else "")
             + (f"; baseline correction: {', '.join(res.baseline)}" if res.baseline else ""))
    print_fn(f"{'metric':<12} {'value':>7} {'target':>7}  ok")
    for k, target in TARGETS.items():
        v = s[k]
        print_fn(f"{k:<12} {v:7.2f} {target:7.2f}  {'yes' if v >= target else 'NO'}")
    print_fn(f"{'top1_group':<12} {s['top1_group']:7.2f}   (truth indistinguishable from top-1)")
    if "top1_detectable" in s:
        print_fn(f"{'gap_shrink':<12} {s['gap_shrink']:7.2f} {TARGETS['shrink']:7.2f}  "
                 f"{'yes' if s['gap_shrink_min'] >= TARGETS['shrink'] else 'NO'}  (median over the runs "
                 f"named first, min {s['gap_shrink_min']:.2f}: share of the gap the effect added that "
                 "the held-out correction closes)")
        if "gap_shrink_change" in s:
            print_fn(f"{'gap_change':<12} {s['gap_shrink_change']:7.2f} {TARGETS['shrink']:7.2f}  "
                     f"{'yes' if s['gap_shrink_change_min'] >= TARGETS['shrink'] else 'NO'}  (the same with "
                     f"the change correction: less the baseline runs' part, min {s['gap_shrink_change_min']:.2f})")
        print_fn(f"{'top1_detect':<12} {s['top1_detectable']:7.2f} {TARGETS['top1']:7.2f}  "
                 f"{'yes' if s['top1_detectable'] >= TARGETS['top1'] else 'NO'}  (the "
                 f"{s['n_detectable']:.0f} single runs whose effect added ≥ {res.detectable_kg:g} kg RMS)")
    if "pairs_top2_detectable" in s:
        v = s["pairs_top2_detectable"]
        print_fn(f"{'pairs_detect':<12} {v:7.2f} {TARGETS['pairs_top2']:7.2f}  "
                 f"{'yes' if v >= TARGETS['pairs_top2'] else 'NO'}  (the {s['n_pairs_detectable']:.0f} "
                 f"pairs each of whose members added ≥ {res.detectable_kg:g} kg RMS on top of the other)")
    if runs:
        print_fn("runs (#: position in the benchmark, for --tasks; u: magnitude draw; added: RMS payload "
                 "error the withheld effect added, and left after the held-out correction (after the "
                 "change correction) [kg]):")
    for r in res.runs if runs else ():
        print_fn(f"  {'#' + str(r.index) if r.index >= 0 else '':>4} {r.kind:<6} {'+'.join(r.truth) or 'none':<38} u={r.magnitude:5.2f} "
                 f"added={r.injected_kg:6.1f} left={r.gap_kg_after:6.1f}"
                 + (f" ({r.gap_kg_after_change:5.1f})" if np.isfinite(r.gap_kg_after_change) else "")
                 + "  "
                 f"selected={','.join(r.selected) or '-'}  shrink={r.shrink:5.2f}"
                 + (f"  members added {' / '.join(f'{m:.1f}' for m in r.member_kg)}" if r.member_kg else ""))
        for w in r.warnings:
            print_fn(f"      ! {w}")
    if res.background and runs:
        print_fn("baseline runs (same recordings, other noise): the payload error they share and "
                 "their noise, RMS [kg], before / after the baseline correction:")
        for b in res.background:
            print_fn(f"  #{b['recording_id']} {b['recording']:<24} {b['payload_kg']:6.0f} kg  shared {b['background_kg']:6.1f} / "
                     f"{b['background_after_kg']:6.1f}   noise {b['noise_kg']:5.1f} / {b['noise_after_kg']:5.1f}")
    labels, M = res.confusion()
    print_fn("confusion (rows truth, columns first selected; nonzero cells):")
    for i, a in enumerate(labels):
        cells = ", ".join(f"{labels[j]}:{M[i, j]}" for j in np.flatnonzero(M[i]))
        if cells:
            print_fn(f"  {a:<22} {cells}")
    return s


def plant_benchmark_main(runs_per_effect: int = 1, n_null: int = 3, seed: int = 0, effects=None,
                         pairs=PLANT_PAIRS,
                         baseline_runs: int = 2, cycles: int = 2, lowpass_hz: float | None = 2.0,
                         protocol: str = "sweeps",
                         background: Sequence[str] = PLANT_BACKGROUND,
                         twins: bool = True, jobs: int = 1, save_dir: str | Path | None = None,
                         baseline_kwargs: dict | None = None, tasks: Iterable[int] | None = None,
                         resume: bool = False, print_fn: Callable = print) -> dict[str, float]:
    """The withheld-effect benchmark on the real plant (long: about four minutes per run with its twin).

    Each run records the reference loader's diagnosis protocol (``protocol``) empty and with
    1024 kg, with the background effects always on and the withheld effect(s) at a magnitude
    drawn in the registry's range (0.3…1 of the way from its low to its high end), weighs the
    recordings with the nominal Weigher, and diagnoses them after the baseline correction of
    ``baseline_runs`` no-effect runs. The protocol's 2 minutes give ≈ 24 blocks of 5 s per
    recording (two working cycles ≈ 14): the sign-flip test over B blocks cannot go below
    p = 2^-B, and Bonferroni over the registry asks for p < 0.01/18.

    ``lowpass_hz`` (default 2 Hz) is passed to :func:`~dynweisys.gap.diagnose.diagnose`: the
    plant's IMU noise, differentiated into angular accelerations, puts a broadband floor of
    ≈ 60 kg RMS on the instantaneous payload error, of which ≈ 17 kg remain below 1–2 Hz,
    where the effects live (measured on no-effect runs after the baseline correction). Most of
    what remains there is not noise but shared by every run (:func:`background_and_noise` of the
    baseline runs, printed with the scores: on the diagnosis protocol 8.4 / 29.5 kg shared against
    1.8 / 5.1 kg noise, empty / 1024 kg; on working cycles 9.3 / 42.8 against 2.0 / 5.5 kg).

    ``background``: effects on in every run (and in the baseline runs) at their defaults: the
    IMU noise, and the seal friction and sensor-line drop every real machine has (the Stribeck
    hump and the asymmetric rod seal act only on top of the seal friction; an oil temperature
    off the reference shows through the line drop). Withheld effects from this list are drawn
    stronger than their default (:func:`plant_simulator`).

    ``twins`` (default on) simulates each run a second time without the withheld effect and
    reports what the effect added to the payload error, and the scores over the runs where
    that is at least 10 kg RMS (a pair also without each of its members: what each adds on top
    of the other, and the pair score over the pairs where both do); ``jobs`` runs that many
    simulations in parallel; ``save_dir`` keeps the runs' tables for :func:`replay_benchmark`;
    ``baseline_kwargs`` are the baseline fit's own settings (e.g. :data:`RICH_BASELINE`);
    ``tasks`` and ``resume`` as in :func:`run_benchmark` (a subset of the runs with the full
    benchmark's draws; continue a cut-off benchmark from its ``save_dir``).

    ``protocol``: ``"sweeps"`` (the default) records
    :func:`dynweisys.sim.scenarios.diagnosis_protocol` (boom sweeps at two speeds and two bucket
    poses, a bucket sweep, a drive over bumps; 2 minutes) empty and with 1024 kg: what a user
    records for a diagnosis, whose pose variety tells apart more of the gravity-lever signatures
    that working cycles leave collinear (extra boom mass, IMU scale, oil mass, hose forces,
    sensor gain); ``"cycles"`` records ``cycles`` working cycles empty and with 1024 kg (the
    default until December 2026; on seed 7 it named fewer effects first, 0.22 against 0.39);
    ``"both"`` records both.
    """
    from dynweisys.sim.scenarios import diagnosis_protocol, working_cycle

    if protocol not in ("cycles", "sweeps", "both"):
        raise ValueError(f"protocol must be 'cycles', 'sweeps' or 'both', got {protocol!r}")

    def scenarios(seed):
        out = []
        if protocol in ("cycles", "both"):
            out += [working_cycle(payload_mass=0.0, cycles=cycles, travel_time=3.0, seed=seed),
                    working_cycle(payload_mass=1024.0, cycles=cycles, travel_time=3.0, seed=seed + 1)]
        if protocol in ("sweeps", "both"):
            k = len(out)
            out += [diagnosis_protocol(payload_mass=0.0, seed=seed + k),
                    diagnosis_protocol(payload_mass=1024.0, seed=seed + k + 1)]
        return out

    simulate = plant_simulator(scenarios, background=tuple(background))
    return benchmark_main(simulate, plant_weigher(), effects=effects, runs_per_effect=runs_per_effect,
                          pairs=pairs, n_null=n_null, seed=seed, magnitude_range=(0.3, 1.0),
                          baseline_runs=baseline_runs, print_fn=print_fn, twins=twins, jobs=jobs,
                          save_dir=save_dir, diagnose_kwargs={"lowpass_hz": lowpass_hz},
                          baseline_kwargs=baseline_kwargs, tasks=tasks, resume=resume)


if __name__ == "__main__":  # pragma: no cover
    benchmark_main()

"""Tests of dynweisys.logic on synthetic job signals with known payloads.

The signal builder below plays the operator: bucket in the pile (reading not determinable),
boom up from the low pose, carry, tip the bucket (bucket stroke increases fast) while the
reading falls to the residual, curl back, boom down. Noise: σ = 15 kg white plus a decaying
3-Hz oscillation after lift-off (the shape of fig. 5.12). The logic sees only what a machine
would give it (reading, flags, strokes); the expected counts and totals come from the script.
"""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynweisys.flags import SampleFlag
from dynweisys.logic import (
    CheckZero,
    Dumped,
    LiftStarted,
    LiftWeighed,
    LogicConfig,
    Overload,
    PartialDump,
    SetDown,
    TruckDone,
    WeighingLogic,
    Zeroed,
    events_to_csv,
    events_to_json,
    save_job,
)
from dynweisys.machine import machine_urdfs

DT = 0.01
LOW, HIGH = 0.95, 1.40  # boom stroke at the low pose / raised [m]; low_stroke threshold 1.0 m
CURLED, TIPPED = 1.20, 1.55  # bucket stroke [m]; tipping increases it


class JobSignal:
    """Append-only builder of (t, m, flag, boom stroke, bucket stroke) at 100 Hz."""

    def __init__(self, seed=0, offset=0.0):
        self.rng = np.random.default_rng(seed)
        self.offset = offset  # zero drift of the gross reading [kg]
        self.t, self.m, self.f, self.boom, self.bucket = [], [], [], [], []

    @property
    def now(self):
        return len(self.t) * DT

    def _add(self, n, m, boom, bucket, flag=0, noise=15.0):
        t0 = self.now
        m = np.broadcast_to(np.asarray(m, float), (n,)) + self.offset + self.rng.normal(0, noise, n)
        if flag:
            m = np.full(n, np.nan)
        self.t += list(t0 + np.arange(n) * DT)
        self.m += list(m)
        self.f += [int(flag)] * n
        self.boom += list(np.broadcast_to(boom, (n,)))
        self.bucket += list(np.broadcast_to(bucket, (n,)))

    def ground(self, seconds, bucket=CURLED):
        """Bucket on the ground / in the pile: not determinable."""
        n = int(round(seconds / DT))
        self._add(n, 0.0, LOW, bucket, flag=SampleFlag.NOT_DETERMINABLE)

    def lift(self, payload, carry=5.0):
        """Boom up in 2 s with the reading rising in 0.3 s and a decaying oscillation, then carry."""
        n = int(round(2.0 / DT))
        k = np.arange(n) * DT
        rise = np.clip(k / 0.3, 0, 1)
        osc = 0.08 * payload * np.exp(-k / 0.5) * np.sin(2 * np.pi * 3 * k)
        self._add(n, payload * rise + osc, LOW + (HIGH - LOW) * k / 2.0, CURLED)
        self._add(int(round(carry / DT)), payload, HIGH, CURLED)

    def dump(self, payload, residual=0.0, hold=1.5):
        """Tip in 0.8 s (0.44 m/s) while the reading falls to the residual, hold, curl back in 1 s."""
        n = int(round(0.8 / DT))
        k = np.arange(n) / n
        self._add(n, payload + (residual - payload) * k, HIGH, CURLED + (TIPPED - CURLED) * k)
        self._add(int(round(hold / DT)), residual, HIGH, TIPPED)
        n = int(round(1.0 / DT))
        self._add(n, residual, HIGH, TIPPED + (CURLED - TIPPED) * np.arange(n) / n)

    def carry(self, payload, seconds):
        self._add(int(round(seconds / DT)), payload, HIGH, CURLED)

    def lower(self, payload=0.0, seconds=2.0):
        """Boom down to the low pose carrying ``payload``; at the bottom the bucket touches ground."""
        n = int(round(seconds / DT))
        self._add(n, payload, HIGH + (LOW - HIGH) * np.arange(n) / n, CURLED)

    def set_down(self, payload):
        """Boom down with the load; the reading falls to zero as the load reaches the ground."""
        self.lower(payload, 2.0)
        n = int(round(0.5 / DT))
        self._add(n, payload * (1 - np.arange(n) / n), LOW, CURLED)
        self._add(int(round(1.0 / DT)), 0.0, LOW, CURLED)

    def dig(self, seconds, junk=3000.0):
        """Bucket in the pile at the low pose: valid-looking but meaningless readings."""
        n = int(round(seconds / DT))
        self._add(n, self.rng.uniform(0.0, junk, n), LOW, CURLED, noise=0.0)

    def arrays(self):
        return (np.array(self.t), np.array(self.m), np.array(self.f), np.array(self.boom),
                np.array(self.bucket))


def _config(**kw):
    base = dict(low_stroke=1.0, truck_target=3000.0, truck_pause=30.0)
    base.update(kw)
    return LogicConfig(**base)


def _job(seed=0):
    """The reference job; returns the signal, the operator actions and the expectations."""
    s = JobSignal(seed, offset=35.0)  # the empty bucket reads +35 kg: needs zeroing
    s.ground(2.0)
    # empty lift: reading +35 kg -> CheckZero(drift); operator zeroes while lifted
    s.lift(0.0, carry=3.0)
    t_zero = s.now - 0.5
    s.lower(0.0)
    s.ground(2.0)
    # truck 1, target 3000 kg: 1024 + 1200 + 800 = 3024 -> target reached (within 50 kg)
    for p in (1024.0, 1200.0, 800.0):
        s.lift(p)
        s.dump(p)
        s.lower(0.0)
        s.ground(3.0)
    t_new = s.now
    # truck 2 (explicit new_truck, target 2500): 1724 full, then 1500 of which 800 dumped
    s.lift(1724.0)
    s.dump(1724.0)
    s.lower()
    s.ground(3.0)
    s.lift(1500.0)  # 1724 + 1500 > 2500 + 50 -> Overload(would_exceed)
    s.dump(1500.0, residual=700.0)  # partial: 800 counted -> 2524, target reached
    s.carry(700.0, 2.0)
    s.set_down(700.0)  # the rest goes back onto the pile: not counted
    s.ground(35.0)  # long pause -> truck 2 done (pause)
    # truck 3: 306 kg
    s.lift(306.0)
    s.dump(306.0)
    s.lower()
    s.ground(2.0)
    actions = [(t_zero, "zero", {}), (t_new, "new_truck", {"target": 2500.0})]
    return s, actions


@pytest.fixture(scope="module")
def job_run():
    s, actions = _job()
    t, m, f, boom, bucket = s.arrays()
    logic = WeighingLogic(_config())
    events = logic.run(t, m, f, boom_stroke=boom, bucket_stroke=bucket, actions=actions)
    return logic, events


def _of(events, cls):
    return [e for e in events if type(e) is cls]


def test_job_counts_lifts_dumps_and_trucks(job_run):
    logic, events = job_run
    tot = logic.totals()
    assert len(_of(events, LiftStarted)) == 7  # 1 empty + 6 loaded
    assert tot.n_lifts == 6 and tot.n_empty_lifts == 1
    assert tot.n_dumps == 5 and tot.n_partial_dumps == 1 and tot.n_set_down == 1
    done = _of(events, TruckDone)
    assert [d.reason for d in done] == ["new_truck", "pause", "end"]
    assert [d.n_dumps for d in done] == [3, 2, 1]
    assert len(tot.trucks) == 3


def test_job_totals_match_the_script(job_run):
    # σ = 15 kg noise: the median of the ≥500 samples of a lift is within ~1 kg, the residual
    # (median over 0.7 s = 70 samples) within ~3 kg; 10 kg is > 3σ of the sum of both.
    logic, events = job_run
    tot = logic.totals()
    np.testing.assert_allclose([tr.total for tr in tot.trucks], [3024.0, 2524.0, 306.0], atol=10.0)
    assert tot.job_total == pytest.approx(5854.0, abs=20.0)
    amounts = [e.amount for e in events if isinstance(e, Dumped)]
    np.testing.assert_allclose(amounts, [1024, 1200, 800, 1724, 800, 306], atol=10.0)
    # the stable reading ≈1 s after lift-off still holds the 0.3-s rise of the reading (the
    # continuous median converges later, fig. 5.12); fig. 5.13's criterion: within ±1 % of the
    # 2000-kg capacity = 20 kg. It is biased low (rise samples), never high.
    weighed = np.array([e.value for e in _of(events, LiftWeighed) if not e.empty])
    truth = np.array([1024, 1200, 800, 1724, 1500, 306])
    np.testing.assert_allclose(weighed, truth, atol=20.0)
    assert np.all(weighed < truth + 3.0)
    assert all(e.quality == "good" for e in _of(events, LiftWeighed))
    part = _of(events, PartialDump)[0]
    assert part.residual == pytest.approx(700.0, abs=10.0)


def test_job_zero_and_warnings(job_run):
    logic, events = job_run
    cz = _of(events, CheckZero)
    assert cz[0].reason == "drift" and cz[0].reading == pytest.approx(35.0, abs=10.0)
    z = _of(events, Zeroed)
    assert len(z) == 1 and z[0].tare == pytest.approx(35.0, abs=5.0)
    assert logic.tare == z[0].tare
    # after zeroing, the empty readings after full dumps are within the zero tolerance
    assert len(cz) == 1
    ov = [(e.scope, e.level) for e in _of(events, Overload)]
    assert ov == [("truck", "target_reached"), ("truck", "would_exceed"), ("truck", "target_reached")]
    assert _of(events, SetDown)[-1].billed == pytest.approx(800.0, abs=10.0)
    assert len(logic.totals().warnings) == 4


def test_job_events_are_in_time_order_and_lift_records(job_run):
    logic, events = job_run
    times = [e.t for e in events]
    assert times == sorted(times)
    outcomes = [r.outcome for r in logic.totals().lifts]
    assert outcomes == ["set_down"] + ["dumped"] * 4 + ["set_down", "dumped"]
    assert [r.truck for r in logic.totals().lifts] == [0, 0, 0, 0, 1, 1, 2]


def test_stream_equals_batch():
    s, _ = _job(seed=3)
    t, m, f, boom, bucket = s.arrays()
    a = WeighingLogic(_config())
    batch = a.run(t, m, f, boom_stroke=boom, bucket_stroke=bucket)
    b = WeighingLogic(_config())
    stream = []
    for i in range(t.size):
        stream += b.update(t[i], m[i], f[i], boom[i], math.nan, bucket[i])
    stream += b.finish()
    assert [e.to_dict() for e in stream] == [e.to_dict() for e in batch]


def test_payload_only_without_motion_hints():
    # no strokes: lift-off and dumps from the reading alone (hysteresis + drop)
    s = JobSignal(seed=5)
    s.ground(1.0)
    for p in (900.0, 1300.0, 600.0):
        s.lift(p)
        s.dump(p)
        s.lower()
        s.ground(2.0)
    t, m, f, _, _ = s.arrays()
    logic = WeighingLogic(truck_pause=0.0)
    events = logic.run(t, m, f)
    amounts = [e.amount for e in _of(events, Dumped)]
    np.testing.assert_allclose(amounts, [900, 1300, 600], atol=10.0)
    assert logic.totals().n_lifts == 3 and logic.totals().n_empty_lifts == 0
    assert all(e.by == "payload" for e in _of(events, LiftStarted))


def test_set_down_without_tipping_is_not_billed():
    s = JobSignal(seed=6)
    s.ground(1.0)
    s.lift(1000.0)
    s.set_down(1000.0)
    s.ground(2.0)
    t, m, f, boom, bucket = s.arrays()
    logic = WeighingLogic(_config())
    events = logic.run(t, m, f, boom_stroke=boom, bucket_stroke=bucket)
    assert not [e for e in events if isinstance(e, Dumped)]
    sd = _of(events, SetDown)
    assert len(sd) == 1 and sd[0].value == pytest.approx(1000.0, abs=10.0) and sd[0].billed == 0.0
    assert logic.totals().n_set_down == 1 and logic.totals().job_total == 0.0


def test_tipping_without_drop_is_no_dump():
    # the operator levels the bucket at height: the bucket stroke moves fast, the reading stays
    s = JobSignal(seed=7)
    s.ground(1.0)
    s.lift(1000.0)
    s.dump(1000.0, residual=1000.0)
    s.carry(1000.0, 2.0)
    s.dump(1000.0)
    s.lower()
    s.ground(1.0)
    t, m, f, boom, bucket = s.arrays()
    events = WeighingLogic(_config()).run(t, m, f, boom_stroke=boom, bucket_stroke=bucket)
    d = [e for e in events if isinstance(e, Dumped)]
    assert len(d) == 1 and type(d[0]) is Dumped and d[0].amount == pytest.approx(1000, abs=10)


def test_check_zero_after_n_lifts_and_time():
    s = JobSignal(seed=8)
    s.ground(1.0)
    for p in (500.0, 600.0, 700.0):
        s.lift(p, carry=2.0)
        s.dump(p)
        s.lower()
        s.ground(1.0)
    t, m, f, boom, bucket = s.arrays()
    logic = WeighingLogic(_config(zero_every_lifts=3, zero_every_time=20.0))
    events = logic.run(t, m, f, boom_stroke=boom, bucket_stroke=bucket)
    reasons = [e.reason for e in _of(events, CheckZero)]
    assert sorted(reasons) == ["lifts", "time"]
    when = {e.reason: e.t for e in _of(events, CheckZero)}
    assert when["time"] == pytest.approx(t[0] + 20.0, abs=DT)
    third = _of(events, LiftWeighed)[2]
    assert when["lifts"] == third.t


def test_job_target_exceeded_and_predictive_warning():
    s = JobSignal(seed=9)
    s.ground(1.0)
    for p in (1000.0, 1000.0):
        s.lift(p)
        s.dump(p)
        s.lower()
        s.ground(1.0)
    t, m, f, boom, bucket = s.arrays()
    logic = WeighingLogic(_config(truck_target=None, job_target=1500.0))
    events = logic.run(t, m, f, boom_stroke=boom, bucket_stroke=bucket)
    ov = _of(events, Overload)
    assert [(e.scope, e.level) for e in ov] == [("job", "exceeded")]
    assert ov[0].excess == pytest.approx(500.0, abs=15.0)


def test_spikes_and_nans_on_the_ground_do_not_start_a_lift():
    rng = np.random.default_rng(10)
    t = np.arange(0, 20, DT)
    m = rng.normal(0, 15, t.size)
    m[rng.random(t.size) < 0.02] = 5000.0  # isolated spikes
    m[rng.random(t.size) < 0.2] = np.nan
    events = WeighingLogic().run(t, m)
    assert events == []


def test_zero_without_empty_reading_raises():
    with pytest.raises(ValueError, match="no empty reading"):
        WeighingLogic().zero(0.0)
    ev = WeighingLogic().zero(0.0, value=12.5)
    assert isinstance(ev[0], Zeroed) and ev[0].tare == 12.5


def test_run_rejects_bad_inputs():
    with pytest.raises(ValueError, match="unknown action"):
        WeighingLogic().run([0.0], [0.0], actions=[(0.0, "tare", {})])
    with pytest.raises(ValueError, match="samples"):
        WeighingLogic().run([0.0, 0.01], [0.0])


def test_exports(job_run, tmp_path):
    logic, events = job_run
    tot = logic.totals()
    rows = list(csv.DictReader(io.StringIO(tot.to_csv(tmp_path / "lifts.csv"))))
    assert len(rows) == 7 and (tmp_path / "lifts.csv").read_text().startswith("index,")
    assert sum(float(r["billed"]) for r in rows) == pytest.approx(tot.job_total)
    trucks = list(csv.DictReader(io.StringIO(tot.to_csv(table="trucks"))))
    assert [float(r["total"]) for r in trucks] == pytest.approx([tr.total for tr in tot.trucks])
    summary = {r["quantity"]: r["value"] for r in csv.DictReader(io.StringIO(tot.to_csv(table="summary")))}
    assert summary["n_lifts"] == "6" and summary["n_trucks"] == "3"
    with pytest.raises(ValueError, match="unknown table"):
        tot.to_csv(table="x")
    doc = json.loads(tot.to_json(tmp_path / "totals.json"))
    assert doc["job_total"] == pytest.approx(tot.job_total) and len(doc["lifts"]) == 7
    evs = json.loads(events_to_json(events, tmp_path / "events.json"))
    assert [e["kind"] for e in evs] == [e.kind for e in events]
    ev_rows = list(csv.DictReader(io.StringIO(events_to_csv(events))))
    assert len(ev_rows) == len(events) and ev_rows[0]["kind"] == "LiftStarted"


def test_config_for_capacity_scales_kg_thresholds():
    c = LogicConfig.for_capacity(4000.0, truck_target=20000.0)
    d = LogicConfig()
    assert c.capacity == 4000.0 and c.truck_target == 20000.0
    assert c.stable_band == 2 * d.stable_band and c.residual_threshold == 2 * d.residual_threshold
    assert c.confirm_time == d.confirm_time and c.dump_bucket_velocity == d.dump_bucket_velocity


# ------------------------------------------------------------------ property-based job test
_cycle = st.tuples(
    st.floats(200.0, 1900.0),  # payload [kg]
    st.one_of(st.just(0.0), st.floats(0.15, 0.6)),  # residual: none or a fraction of the payload
    st.booleans(),  # a 0.5-s burst of flagged samples while carried
)


@settings(max_examples=15, deadline=None)
@given(cycles=st.lists(_cycle, min_size=1, max_size=3), seed=st.integers(0, 2**16))
def test_random_jobs_bill_what_was_dumped(cycles, seed):
    s = JobSignal(seed)
    s.ground(1.0)
    expected, n_partial = [], 0
    for payload, res, burst in cycles:
        residual = res * payload
        if residual < 100.0:  # keep clear of the 50-kg residual threshold
            residual = 0.0
        s.lift(payload, carry=2.0)
        if burst:
            s._add(50, payload, HIGH, CURLED, flag=SampleFlag.END_STROKE)
            s.carry(payload, 1.5)
        s.dump(payload, residual=residual)
        expected.append(payload - residual)
        if residual:
            n_partial += 1
            s.carry(residual, 1.5)
            s.dump(residual)  # the rest follows into the same truck
            expected.append(residual)
        s.lower()
        s.ground(2.0)
    t, m, f, boom, bucket = s.arrays()
    logic = WeighingLogic(_config(truck_target=None, truck_pause=0.0))
    events = logic.run(t, m, f, boom_stroke=boom, bucket_stroke=bucket)
    amounts = [e.amount for e in events if isinstance(e, Dumped)]
    assert len(amounts) == len(expected)
    # lift value ±1 kg, residual medians ±3 kg: σ = 2.9 kg per dump (measured over 3 000 seeds of
    # a 200-kg lift with a 100-kg residual, max 13.2 kg); 15 kg = 5σ. A bound of 10 kg (3.4σ)
    # failed one dump in 300, by estimate one CI run in ten (seed 4985 did)
    np.testing.assert_allclose(amounts, expected, atol=15.0)
    tot = logic.totals()
    assert tot.n_lifts == len(cycles) and tot.n_partial_dumps == n_partial
    assert tot.job_total == pytest.approx(sum(amounts))
    assert [e.t for e in events] == sorted(e.t for e in events)


def test_save_job(job_run, tmp_path):
    logic, _ = job_run
    paths = save_job(logic, tmp_path / "job")
    assert all(p.is_file() for p in paths.values())
    assert json.loads(paths["totals_json"].read_text())["n_lifts"] == 6
    assert len(paths["trucks_csv"].read_text().splitlines()) == 4


def test_digging_at_the_low_pose_is_not_a_lift():
    # reading junk up to 3000 kg while the bucket is in the pile (boom low): no lift-off until
    # the boom leaves the low pose, so the junk never enters the lift's median
    s = JobSignal(seed=11)
    s.ground(1.0)
    s.dig(3.0)
    s.lift(1024.0)
    s.dump(1024.0)
    s.lower()
    s.dig(3.0)
    t, m, f, boom, bucket = s.arrays()
    logic = WeighingLogic(_config())
    events = logic.run(t, m, f, boom_stroke=boom, bucket_stroke=bucket)
    starts = _of(events, LiftStarted)
    assert len(starts) == 1 and starts[0].t_lift_off >= 4.0
    (d,) = _of(events, Dumped)
    assert d.amount == pytest.approx(1024.0, abs=10.0)


def test_subtract_mode_takes_material_back_out():
    # truck target 1500: 1000 + 800 exceeds it; the operator lifts 300 kg back out of the truck
    s = JobSignal(seed=12)
    s.ground(1.0)
    for p in (1000.0, 800.0):
        s.lift(p)
        s.dump(p)
        s.lower()
        s.ground(1.0)
    t_sub = s.now
    s.lift(300.0)
    s.dump(300.0)
    s.lower()
    s.ground(1.0)
    t, m, f, boom, bucket = s.arrays()
    logic = WeighingLogic(_config(truck_target=1500.0))
    events = logic.run(t, m, f, boom_stroke=boom, bucket_stroke=bucket,
                       actions=[(t_sub, "subtract_next", {})])
    amounts = [e.amount for e in _of(events, Dumped)]
    np.testing.assert_allclose(amounts, [1000.0, 800.0, -300.0], atol=10.0)
    assert logic.totals().trucks[0].total == pytest.approx(1500.0, abs=20.0)
    assert [r.subtract for r in logic.totals().lifts] == [False, False, True]
    ov = [e.level for e in _of(events, Overload)]
    # no would_exceed for the subtracting lift; back at the target after it
    assert ov == ["would_exceed", "exceeded", "target_reached"]


def test_flags_exclude_readings_except_accepted_ones():
    # a lift whose first 2 s carry a wrong reading flagged END_STROKE: excluded from the value;
    # STANDSTILL-flagged readings are used (accept_flags default)
    t = np.arange(0, 12, DT)
    lifted = (t > 1) & (t < 8)
    m = np.where(lifted, 1000.0, 0.0)
    f = np.zeros(t.size, dtype=np.int64)
    bad = (t > 1) & (t < 3)
    m[bad] = 1500.0
    f[bad] = SampleFlag.END_STROKE
    f[(t > 3) & (t < 8)] = SampleFlag.STANDSTILL
    events = WeighingLogic().run(t, m, f)
    (w,) = _of(events, LiftWeighed)
    assert w.value == 1000.0 and w.t > 3.0
    strict = WeighingLogic(accept_flags=0).run(t, m, f)
    assert not _of(strict, LiftStarted)  # nothing valid: no lift


def test_t_release_marks_where_the_lifted_readings_end():
    """t_release lies at the start of the builder's drop (tip or set-down), within the confirm
    times, and the readings from lift-off + 1 s up to it are the lifted load's."""
    s = JobSignal(seed=11)
    s.ground(1.0)
    s.lift(1000.0)
    t_tip = s.now
    s.dump(1000.0)
    s.lower()
    s.ground(2.0)
    s.lift(800.0)
    t_down = s.now + 2.0  # set_down lowers for 2 s, then the reading falls
    s.set_down(800.0)
    s.ground(2.0)
    t, m, f, boom, bucket = s.arrays()
    logic = WeighingLogic(_config())
    logic.run(t, m, f, boom_stroke=boom, bucket_stroke=bucket)
    lifts = logic.totals().lifts
    assert [r.outcome for r in lifts] == ["dumped", "set_down"]
    for r, t_drop, p in zip(lifts, (t_tip, t_down), (1000.0, 800.0), strict=True):
        assert r.t_lift_off < r.t_release <= r.t_end
        assert t_drop - 0.3 <= r.t_release <= t_drop + 0.5
        held = (t >= r.t_lift_off + 1.0) & (t < r.t_release) & np.isfinite(m)
        # the builder's noise is 15 kg: a reading more than 5 σ off has begun to fall
        assert held.sum() > 100 and np.percentile(np.abs(m[held] - p), 99) < 75.0


@pytest.mark.parametrize("urdf", machine_urdfs(), ids=lambda p: p.stem)
def test_config_for_machine_takes_dump_direction_from_the_kinematics(urdf):
    """Tipping the tool (φ_4 up, nose down) moves the tool cylinder the way ``dump_direction``
    says: checked with the strokes of two poses, not with the levers the config uses."""
    from dynweisys.model import LoaderModel

    lm = LoaderModel(urdf)
    c = LogicConfig.for_machine(lm)
    (lo1, hi1), (lo2, hi2) = lm.limits[lm.spec.j1], lm.limits[lm.spec.j2]
    a, b = 0.5 * (lo1 + hi1), 0.5 * (lo2 + hi2)
    tool = lm.spec.functions[1]
    ds = lm.strokes(a, b + 0.02)[tool] - lm.strokes(a, b - 0.02)[tool]
    assert c.dump_direction == (1 if ds > 0 else -1)
    assert c.capacity == lm.spec.capacity and c.lift_on == pytest.approx(100.0 * lm.spec.capacity / 2000.0)


def test_trace_gives_the_state_of_every_sample():
    s = JobSignal(seed=12)
    s.ground(1.0)
    s.lift(1000.0)
    s.dump(1000.0)
    s.lower()
    s.ground(2.0)
    t, m, f, boom, bucket = s.arrays()
    logic = WeighingLogic(_config())
    logic.run(t, m, f, boom_stroke=boom, bucket_stroke=bucket)
    assert logic.trace.shape == t.shape
    assert set(logic.trace) <= {"ground", "lifted", "dropping", "dumping"}
    lift = logic.totals().lifts[0]
    held = (t > lift.t_lift_off + 0.5) & (t < lift.t_release)
    assert np.all(logic.trace[held] == "lifted")
    assert np.all(logic.trace[t < 0.9] == "ground") and np.any(logic.trace == "dumping")

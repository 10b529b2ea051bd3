"""The weighing logic on a loading job simulated on the plant (issue #8): two trucks, two bucket
cycles each, bucket fills drawn by the scenario, every realistic effect on, the calibrated unit.

The logic sees only the Weigher's output (reading, flags, strokes) and the operator's "new truck"
press between the trucks; the expected lifts, dumps and truck totals come from the plant's truth.
Measured (seed 4): each dump billed 30–60 kg low (bucket material, 0.9 t per fill), truck 1
1790 kg against 1891 kg; the bound per dump is 3 % of capacity.
"""

from __future__ import annotations

import numpy as np
import pytest

from dynweisys.demo import CALIBRATED_UNIT, default_calibration
from dynweisys.logic import LogicConfig, WeighingLogic
from dynweisys.machine import reference_urdf
from dynweisys.weigher import Weigher


@pytest.fixture(scope="module")
def job():
    from dynweisys.sim.plant import Plant
    from dynweisys.sim.scenarios import multi_truck_job, resolve_effects

    sc = multi_truck_job(trucks=2, cycles_per_truck=2, travel_time=3.0, seed=4)
    plant = Plant(effects=resolve_effects("realistic"), payload=sc.payload, terrain=sc.terrain, seed=4,
                  unit=CALIBRATED_UNIT)
    rec, truth = plant.run(sc, progress=False)
    res = Weigher(reference_urdf(), default_calibration()).run(rec)
    return rec, truth, res


def _dumps_from_truth(truth, n):
    """(time, mass) of each dump: the true load falls to zero in the truck."""
    m = np.asarray(truth.channels["payload_mass"], float)[:n]
    t = truth.time[:n]
    out = []
    falling = np.flatnonzero((m[:-1] > 1.0) & (np.diff(m) < 0))
    if falling.size:
        starts = falling[np.r_[True, np.diff(falling) > 1]]
        out = [(float(t[i]), float(m[i])) for i in starts]
    return out


def test_job_lifts_dumps_and_truck_totals(job):
    rec, truth, res = job
    dumps = _dumps_from_truth(truth, len(rec.time))
    assert len(dumps) == 4
    t_new_truck = 0.5 * (dumps[1][0] + dumps[2][0])  # the operator presses "new truck" in between
    lm = Weigher(reference_urdf()).lm
    logic = WeighingLogic(LogicConfig.for_machine(lm, truck_pause=0.0))
    logic.run(res.time, res.mass, res.flags, boom_stroke=res.signals["stroke_boom"],
              boom_velocity=res.signals["stroke_velocity_boom"], bucket_stroke=res.signals["stroke_bucket"],
              actions=[(t_new_truck, "new_truck", {})])
    tot = logic.totals()
    assert tot.n_dumps == 4 and tot.n_partial_dumps == 0
    billed = [r for r in tot.lifts if not r.empty and r.billed]
    assert len(billed) == 4
    cap = lm.spec.capacity
    for r, (_, m_true) in zip(billed, dumps, strict=True):
        assert abs(r.billed - m_true) < 0.03 * cap, (r.billed, m_true)  # each dump within 3 % of capacity
    trucks = [tr for tr in tot.trucks if tr.n_dumps]
    assert [tr.n_dumps for tr in trucks] == [2, 2]
    for k, (tr, pair) in enumerate(zip(trucks, (dumps[:2], dumps[2:]), strict=True)):
        # the truck's total is the sum of its billed dumps, and as close to the truth as they are
        assert tr.total == pytest.approx(sum(r.billed for r in billed[2 * k: 2 * k + 2]))
        true_total = sum(m for _, m in pair)
        assert abs(tr.total - true_total) < 2 * 0.03 * cap, (tr.total, true_total)
    assert tot.job_total == pytest.approx(sum(tr.total for tr in trucks))

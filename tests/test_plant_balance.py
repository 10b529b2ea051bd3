"""Plant and estimator agree where they should: the torque balance in motion (issue: plant).

With every effect off, the estimator's static model (fed the plant's chamber pressures) and its
full multi-body model (fed the plant's true kinematics and the chassis' true specific force and
rates at S2) must close the torque balance of a 1000 kg payload in motion: the payload they imply
is the true one to within 0.5 % of it. Two independent engines (MuJoCo in the plant, Pinocchio in
the estimator) and two formulations (constrained forward dynamics vs RNEA through the closure
reduction) meet here. The angular accelerations are finite differences of the true rates at the
100 Hz output, which is why the check uses steady motion (|φ̈_BM| < 0.2 rad/s²).
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def ideal_lift():
    from dynweisys.sim.effects import PlantEffects
    from dynweisys.sim.plant import Plant
    from dynweisys.sim.scenarios import configuration_1

    sc = configuration_1(payload_mass=1000.0, speeds=(0.08,), low=0.1, high=0.8, bucket=0.4, dwell=0.5, seed=7)
    return Plant(None, effects=PlantEffects(), as_built=sc.as_built, payload=sc.payload, terrain=sc.terrain,
                 seed=7).run(sc, progress=False)


def test_torque_balance_closes_in_motion(ideal_lift):
    from dynweisys.dynamics import ChainGeometry, ImuReading, base_motion_from_imu, imu_mount
    from dynweisys.model import LoaderModel
    from dynweisys.payload import PayloadSolver
    from dynweisys.static import StaticModel

    _, truth = ideal_lift
    T, t = truth.channels, truth.time
    lm = LoaderModel()
    pb, p4, dpb, dp4 = T["phi_bm"], T["phi_4"], T["phi_bm_rate"], T["phi_4_rate"]
    ddpb, ddp4 = np.gradient(dpb, t), np.gradient(dp4, t)
    pressures = {f"{fn}_{s}": T[f"p_{fn}_{s}_chamber"] for fn in lm.functions for s in "ab"}
    v = {fn: T[f"stroke_rate_{lm.spec.cylinders_of(fn)[0].name}"] for fn in lm.functions}
    st = StaticModel(lm, friction=None).torques_batch(pb, p4, pressures, v)
    ch = {k[:-5]: np.asarray(x) for k, x in T.items() if k.startswith("s2_") and k.endswith("_true")}
    for a in "xyz":
        ch[f"s2_dg{a}"] = np.gradient(ch[f"s2_g{a}"], t)
    base = base_motion_from_imu(ChainGeometry.from_loader(lm), imu_mount(lm, "S2", axes=("ax", "ay", "az", "gx", "gy", "gz")),
                                ImuReading.from_channels(ch, "S2"))
    est = PayloadSolver(lm, "full").solve_batch(st.tq1_meas, st.tq2_meas, pb, p4, dpb, dp4, ddpb, ddp4, base)
    err = est.mass - 1000.0
    steady = (np.abs(v["boom"]) > 0.02) & (np.abs(ddpb) < 0.2) & np.isfinite(err)
    assert steady.sum() > 500
    assert abs(np.median(err[steady])) < 0.5  # measured −0.11 kg
    assert np.percentile(np.abs(err[steady]), 95) < 5.0  # 0.5 % of 1000 kg; measured 2.6 kg

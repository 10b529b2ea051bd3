"""Quickstart: simulate a lift with a known payload on the plant and weigh the recording.

    python examples/quickstart.py --payload 1024
"""

from __future__ import annotations

import argparse

import numpy as np

from dynweisys.demo import default_calibration, lifted_mask
from dynweisys.weigher import Weigher


def main(payload: float = 1024.0, seed: int = 0) -> float:
    from dynweisys.sim.plant import Plant  # the plant plays "the real loader"
    from dynweisys.sim.scenarios import configuration_1, resolve_effects

    scenario = configuration_1(payload_mass=payload, speeds=(0.06,), seed=seed)
    plant = Plant(None, effects=resolve_effects("realistic"), payload=scenario.payload, seed=seed)
    recording, truth = plant.run(scenario)
    weigher = Weigher(calibration=default_calibration())  # sees only the recording
    result = weigher.run(recording)
    lifted = lifted_mask(truth, recording.time)
    median = float(np.median(result.mass[result.valid & lifted]))
    print(f"true {payload:.0f} kg, DynWeiSys median {median:.1f} kg "
          f"({100 * (median - payload) / weigher.lm.spec.capacity:+.2f} % of capacity)")
    return median


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--payload", type=float, default=1024.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    main(a.payload, a.seed)

"""Weigh a data-logger recording (CSV with a channel mapping, MDF4, or the project's own format).

    python examples/weigh_a_recording.py RECORDING.csv --mapping logger.toml --calibration calibration/jd683_nsl.toml
"""

from __future__ import annotations

import argparse

import numpy as np

from dynweisys.filters import continuous_median
from dynweisys.importers import load_mapping, read_any
from dynweisys.logic import LogicConfig, WeighingLogic
from dynweisys.weigher import Weigher


def main(recording: str, mapping: str | None = None, machine: str | None = None, calibration: str | None = None):
    if mapping:
        channels, options = load_mapping(mapping)
        rec = read_any(recording, mapping=channels, **options)
    else:
        rec = read_any(recording)
    weigher = Weigher(machine, calibration)
    result = weigher.run(rec)
    stroke = result.signals.get("stroke_boom")
    logic = WeighingLogic(LogicConfig.for_machine(weigher.lm))  # thresholds, dump direction, pile pose
    events = logic.run(result.time, result.mass, result.flags, boom_stroke=stroke,
                       boom_velocity=result.signals.get("stroke_velocity_boom"),
                       bucket_stroke=result.signals.get("stroke_bucket"))
    filtered = continuous_median(result.time, result.mass, result.valid)
    print(f"{len(result)} samples; last continuous median {filtered[np.isfinite(filtered)][-1] if np.isfinite(filtered).any() else float('nan'):.1f} kg")
    for e in events:
        print(e)
    print(logic.totals().to_dict())
    return result


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("recording")
    ap.add_argument("--mapping")
    ap.add_argument("--machine")
    ap.add_argument("--calibration")
    a = ap.parse_args()
    main(a.recording, a.mapping, a.machine, a.calibration)

"""Calibrate a loader from recordings of the empty machine and write its calibration record.

Record these manoeuvres (thesis 3.5, 3.6, 4.1.2.2, 4.6.2, A.8): static poses for the IMUs, a slow
empty boom up/down (≈15 mm/s cylinder speed), boom and bucket up/down at several speeds, a slow and a
fast lift with one unchanged payload; then:

    python examples/calibrate_your_loader.py --machine urdf/jd683_nsl.urdf --workdir my_recordings

Here the recordings are simulated so that the script runs as it is.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dynweisys.calibration.procedures import calibrate_main


def main(machine: str | None = None, workdir: str = "calibration_recordings", output: str = "my_loader.toml",
         seed: int = 1) -> Path:
    from dynweisys.sim.scenarios import simulate_main  # stand-in for the data logger

    work = Path(workdir)
    poses = simulate_main("calibration_static_poses", seed=seed, out_dir=work, urdf_path=machine, effects="realistic")
    slow = simulate_main("calibration_slow_boom", seed=seed, out_dir=work, urdf_path=machine, effects="realistic")
    calibrate_main("imu", [poses["recording"]], machine=machine, output=output)
    calibrate_main("reduced_model", [slow["recording"]], machine=machine, output=output, plot=True)
    print(f"wrote {output}")
    return Path(output)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--machine", default=None)
    ap.add_argument("--workdir", default="calibration_recordings")
    ap.add_argument("-o", "--output", default="my_loader.toml")
    a = ap.parse_args()
    main(a.machine, a.workdir, a.output)

"""Shared fixtures: short plant recordings, simulated once per test session.

The plant (dynweisys.sim) plays "the real loader"; tests may use it and its ground truth, the
estimator under test may not.
"""

from __future__ import annotations

import pytest


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: long plant simulations, excluded from the default run")


@pytest.fixture(scope="session")
def plant_lift():
    """≈10 s: a 1024 kg test weight lifted from the boom end stop and lowered, realistic effects
    and sensor errors on (seed 3). Returns (Recording, GroundTruth)."""
    from dynweisys.sim.plant import Plant
    from dynweisys.sim.scenarios import configuration_1, resolve_effects

    sc = configuration_1(payload_mass=1024.0, speeds=(0.08,), low=0.0, high=0.6, bucket=0.35, dwell=1.0, seed=3)
    plant = Plant(None, effects=resolve_effects("realistic"), as_built=sc.as_built, payload=sc.payload,
                  terrain=sc.terrain, seed=3)
    return plant.run(sc, progress=False)


def _reference_script():
    """``scripts/make_reference_calibration.py`` as a module (the operator of the calibration)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "make_reference_calibration.py"
    spec = importlib.util.spec_from_file_location("make_reference_calibration", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def plant_reference(tmp_path_factory):
    """The reference calibration chain on the plant (slow: ≈ 8 min of simulation with 2
    processes; set DYNWEISYS_CALIBRATION_WORK to a directory to keep and reuse the recordings).
    Returns (script module, work dir, fitted procedures, comparison with the plant's truth)."""
    import os
    from pathlib import Path

    M = _reference_script()
    work = Path(os.environ.get("DYNWEISYS_CALIBRATION_WORK") or tmp_path_factory.mktemp("plant_cal"))
    M.simulate(work, seed=1, jobs=2, reuse=True)
    procs = M.calibrate(work)
    return M, work, procs, M.compare_with_truth(work, procs)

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

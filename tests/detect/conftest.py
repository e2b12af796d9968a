import numpy as np
import pytest

from socc import Truth, concatenate
from socc.cavity import Station
from socc.cavity.scenarios import make_scenario, simulate


def run(name, n_cavities, n_pulses, seed, **station):
    rng = np.random.default_rng(seed)
    config, scenario = make_scenario(name, n_cavities, rng, **station)
    parts = list(simulate(scenario, Station(config, rng), n_pulses, chunk=64))
    return concatenate([p[0] for p in parts]), Truth.concatenate([p[1] for p in parts])


@pytest.fixture(scope="session")
def ramp():
    return run("quench-ramp", 4, 420, seed=101)


@pytest.fixture(scope="session")
def faulty():
    return run("faults", 4, 300, seed=102)


@pytest.fixture(scope="session")
def beamy():
    """A 4-cavity station with beam switched on, off and changed (0.5-5 mA) at random pulses."""
    return run("beam", 4, 360, seed=103)

"""The first run's background compile: the child compiles what a detector then loads."""

import numpy as np

from socc import _background_compile
from socc.cavity import Station, StationConfig
from socc.cavity.scenarios import records_to_batch
from socc.detect import _fast
from socc.detect.features import pulse_features


def _batch(beam=False):
    rng = np.random.default_rng(2)
    config = StationConfig.tesla(2, rng)
    station = Station(config, rng)
    batch = records_to_batch([station.step(0.8 * config.quench_limit) for _ in range(3)], config)
    if beam:
        batch = batch.replace(beam_current=np.full((3, batch.n_samples), 2.0))
    return batch


def test_the_child_compiles_the_specialisation_the_detector_uses():
    for beam in (False, True):
        pulse_features(_batch(beam), "physics")        # the detector's own call, with and without beam
    used = set(_fast._features_run.signatures)
    _background_compile.compile_features()          # what the child process runs
    assert set(_fast._features_run.signatures) == used and len(used) == 1


def test_no_child_when_cached_or_switched_off(monkeypatch):
    assert _background_compile.start() is None      # this checkout's cache holds the kernel (used above)
    monkeypatch.setenv("SOCC_BACKGROUND_COMPILE", "0")
    monkeypatch.setattr(_background_compile, "_cached", lambda dispatcher: False)
    assert _background_compile.start() is None

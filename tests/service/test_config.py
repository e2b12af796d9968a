"""Station configuration files and facility name mappings."""

from pathlib import Path

import numpy as np
import pytest

from socc.service.channels import ChannelMap
from socc.service.config import ConfigError, ServiceConfig, dump_config, load_config

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def test_the_example_for_socc_ioc_loads_with_the_contract_keys():
    config = load_config(EXAMPLES / "station-sim.toml")
    assert config.cavities == ("C1", "C2", "C3", "C4")
    assert config.hard_max_of("C2") == 30.0 and config.stale_s == 1.0 and config.limits["C3"] == 29.5
    assert config.channels.waveform_pvs("SIM:A1:", "C1")[("probe", 0)] == "SIM:A1:C1:PROBE:I"


def test_an_lcls2_style_mapping_gives_its_names_and_converts_amplitude_phase():
    config = load_config(EXAMPLES / "station-lcls2.toml")
    channels = config.channels
    names = channels.waveform_pvs("ACCL:L1B:", "0210")
    assert names[("probe", 0)] == "ACCL:L1B:0210:CAV:AWF" and names[("probe", 1)] == "ACCL:L1B:0210:CAV:PWF"
    assert names[("reflected", 1)] == "ACCL:L1B:0210:REV:PWF"
    assert channels.pv("setpoint", "ACCL:L1B:", "0210") == "ACCL:L1B:0210:ADES"
    # 16 MV at 30 degrees: 16 * 0.963 MV/m with that phase, and back
    field = channels.combine(np.array([16.0]), np.array([30.0]))
    assert np.allclose(field, 16.0 * 0.963 * np.exp(1j * np.pi / 6))
    amplitude, phase = channels.split(field)
    assert np.allclose(amplitude, 16.0) and np.allclose(phase, 30.0)
    assert channels.setpoint_out(channels.setpoint_in(15.0)) == pytest.approx(15.0)


@pytest.mark.parametrize("example", ["station-sim.toml", "station-lcls2.toml"])
def test_rows_of_every_cavity_combine_as_one_by_one(example):
    channels = load_config(EXAMPLES / example).channels
    rng = np.random.default_rng(4)
    firsts = [rng.uniform(1, 20, 7).astype(np.float32) for _ in range(3)]
    seconds = [rng.uniform(-90, 90, 7) for _ in range(3)]
    rows = channels.combine_rows(firsts, seconds)
    assert rows.dtype == np.complex128 and rows.shape == (3, 7)
    assert np.array_equal(rows, channels.combine(np.stack(firsts), np.stack(seconds)))
    with pytest.raises(ValueError):     # a waveform of another length is not silently cut
        channels.combine_rows(firsts, seconds[:2] + [seconds[2][:5]])


def test_dump_and_load_round_trip(tmp_path):
    config = ServiceConfig(cavities=("C1", "C2"), limits={"C1": 25.0, "C2": 27.5}, hard_max={"C1": 27.0, "C2": 30.0},
                           rise_limit=0.05)
    path = tmp_path / "station.toml"
    path.write_text(dump_config(config))
    again = load_config(path)
    assert again.limits == config.limits and again.hard_max == config.hard_max and again.rise_limit == 0.05


@pytest.mark.parametrize("text, message", [
    ("[station]\ncavities = ['C1']\nhard_max = 'high'\n", "station.hard_max must be a finite number"),
    ("[station]\ncavities = ['C1']\nstale_s = -1\n", "stale_s must be > 0"),
    ("[station]\ncavities = ['C1', 'C1']\n", "unique"),
    ("[station]\ncavities = ['C1']\n[limits]\nC9 = 20.0\n", "C9"),
    ("[station]\ncavities = ['C1']\n[detecter]\n", "unknown table"),
    ("[station]\ncavities = ['C1']\n[detector]\nthreshhold = 3\n", "threshhold"),
    ("[station]\ncavities = ['C1']\n[channels]\nform = 'polar'\n", "channels.form"),
    ("[station]\ncavities = ['C1']\n[channels]\nprobe = ['A', 'B']\n", "must contain {C}"),
    ("[station\n", "not valid TOML"),
    ("[limits]\nC1 = 20.0\n", "station.cavities is missing"),
])
def test_a_wrong_key_is_refused_by_name(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_config(path)


def test_channel_maps_refuse_what_cannot_work():
    with pytest.raises(ConfigError, match="amplitude_scale"):
        ChannelMap(amplitude_scale=0)
    with pytest.raises(ConfigError, match="phase_units"):
        ChannelMap(phase_units="grad")

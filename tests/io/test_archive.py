"""Pulse archives: round trip, the contract read from a plain h5py file, refusals, crash safety."""

import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from socc import PulseBatch, Truth
from socc.errors import ArchiveFormatError
from socc.io import ArchiveWriter, archive_info, iter_archive, read_archive


def _batch(rng, n_pulses=3, n_cav=2, n_samples=16, dtype=np.complex128, first_id=100):
    probe = (rng.normal(size=(n_pulses, n_cav, n_samples)) + 1j * rng.normal(size=(n_pulses, n_cav, n_samples)))
    forward = probe * 0.5
    return PulseBatch(forward.astype(dtype), probe.astype(dtype), reflected=(probe - forward).astype(dtype),
                      sample_rate_hz=1e6, pulse_id=first_id + np.arange(n_pulses) * 3,
                      timestamp=1.7e9 + np.arange(n_pulses) / 10, setpoint=rng.uniform(10, 20, (n_pulses, n_cav)),
                      cavities=[f"C{i}.M1.A2.L1" for i in range(n_cav)])


def _truth(rng, n_pulses, n_cav):
    return Truth(label=rng.integers(0, 6, (n_pulses, n_cav)).astype(np.int8), q0_min=rng.uniform(1e6, 1e10, (n_pulses, n_cav)),
                 half_bandwidth_hz=rng.uniform(140, 150, (n_pulses, n_cav)), detuning_hz=rng.normal(size=(n_pulses, n_cav)),
                 quench_limit=rng.uniform(20, 30, n_cav), fault=np.full((n_pulses, n_cav), "probe-glitch"))


@given(st.integers(1, 5), st.integers(1, 3), st.integers(2, 40), st.sampled_from([np.complex64, np.complex128]),
       st.integers(1, 3))
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_round_trip_is_bit_exact(tmp_path, n_pulses, n_cav, n_samples, dtype, n_chunks):
    rng = np.random.default_rng(n_pulses * 100 + n_cav)
    path = tmp_path / f"rt-{n_pulses}-{n_cav}-{n_samples}-{np.dtype(dtype).name}-{n_chunks}.h5"
    batches = [_batch(rng, n_pulses, n_cav, n_samples, dtype, first_id=1000 * i) for i in range(n_chunks)]
    truths = [_truth(rng, n_pulses, n_cav) for _ in range(n_chunks)]
    truths = [Truth(**{**t.__dict__, "quench_limit": truths[0].quench_limit}) for t in truths]
    with ArchiveWriter(path, batches[0].cavities, n_samples, dtype=dtype, truth=True,
                       quench_limit=truths[0].quench_limit, overwrite=True) as writer:
        for b, t in zip(batches, truths):
            writer.append(b, t)
    batch, truth = read_archive(path)
    for name in ("probe", "forward", "reflected", "pulse_id", "timestamp", "setpoint"):
        expected = np.concatenate([getattr(b, name) for b in batches])
        assert getattr(batch, name).dtype == expected.dtype
        assert np.array_equal(getattr(batch, name), expected), name
    assert batch.cavities == batches[0].cavities
    for name in ("label", "q0_min", "half_bandwidth_hz", "detuning_hz", "fault"):
        assert np.array_equal(getattr(truth, name), np.concatenate([getattr(t, name) for t in truths])), name


PLAIN_WRITER = """
import h5py, numpy as np
rng = np.random.default_rng(0)
with h5py.File(PATH, "w") as f:
    f.attrs["format"] = "socc-pulse-archive"
    f.attrs["version"] = 1
    f.attrs["sample_rate_hz"] = 9.03e6
    f.attrs["f0_hz"] = 1.3e9
    f.attrs["cavities"] = ["C1.M1.A2.L1", "C2.M1.A2.L1"]
    f.attrs["station"] = "A2.L1"
    probe = (rng.normal(size=(4, 2, 50)) + 1j * rng.normal(size=(4, 2, 50))).astype(np.complex64)
    f["probe"] = probe
    f["forward"] = probe / 2
    f["pulse_id"] = np.array([5, 6, 9, 10], dtype=np.int64)
    f["timestamp"] = 1.7e9 + np.arange(4) / 10.0
    f["setpoint"] = np.array([20.0, 20.0, 21.0, 21.0])
"""


def test_a_file_written_by_a_plain_h5py_script_is_read(tmp_path):
    path = tmp_path / "outside.h5"
    subprocess.run([sys.executable, "-c", f"PATH = {str(path)!r}\n" + PLAIN_WRITER], check=True)
    batch, truth = read_archive(path)
    assert truth is None
    assert batch.shape == (4, 2, 50) and batch.sample_rate_hz == 9.03e6 and batch.station == "A2.L1"
    assert batch.cavities == ("C1.M1.A2.L1", "C2.M1.A2.L1")
    assert batch.pulse_id.tolist() == [5, 6, 9, 10]
    assert batch.reflected is None and batch.setpoint.tolist() == [20.0, 20.0, 21.0, 21.0]
    with h5py.File(path) as f:
        assert np.array_equal(batch.probe, f["probe"][()])


def _plain(tmp_path, edit):
    path = tmp_path / "bad.h5"
    subprocess.run([sys.executable, "-c", f"PATH = {str(path)!r}\n" + PLAIN_WRITER], check=True)
    with h5py.File(path, "a") as f:
        edit(f)
    return path


def _replace(name, value):
    def edit(f):
        del f[name]
        f[name] = value
    return edit


@pytest.mark.parametrize("edit, message", [
    (lambda f: f.attrs.__setitem__("format", "other"), "root attribute 'format' is 'other'"),
    (lambda f: f.attrs.__setitem__("version", 2), "root attribute 'version'"),
    (lambda f: f.attrs.__delitem__("sample_rate_hz"), "'sample_rate_hz' is missing"),
    (lambda f: f.attrs.__delitem__("cavities"), "'cavities' is missing"),
    (lambda f: f.attrs.__setitem__("cavities", ["only one"]), "names 1 cavities but 'probe' has 2"),
    (lambda f: f.__delitem__("forward"), "dataset 'forward' is missing"),
    (lambda f: f.__delitem__("pulse_id"), "dataset 'pulse_id' is missing"),
    (_replace("probe", np.zeros((4, 2, 50))), "'probe' has dtype float64"),
    (_replace("forward", np.zeros((4, 2, 49), np.complex64)), "'forward' has shape"),
    (_replace("pulse_id", np.array([5, 6, 6, 7])), "repeated id 6 at pulse 2"),
    (_replace("pulse_id", np.array([5, 6, 4, 7])), "decreasing id 4"),
    (_replace("timestamp", np.zeros(3)), "'timestamp' has shape"),
])
def test_nonconforming_files_are_refused_naming_the_first_problem(tmp_path, edit, message):
    path = _plain(tmp_path, edit)
    with pytest.raises(ArchiveFormatError, match=message) as info:
        read_archive(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_truncated_and_foreign_files_are_refused(tmp_path):
    path = tmp_path / "full.h5"
    subprocess.run([sys.executable, "-c", f"PATH = {str(path)!r}\n" + PLAIN_WRITER], check=True)
    cut = tmp_path / "cut.h5"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 3])
    with pytest.raises(ArchiveFormatError, match="cut.h5"):
        read_archive(cut)
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    with pytest.raises(ArchiveFormatError, match="not a readable HDF5 file"):
        read_archive(text)
    with pytest.raises(ArchiveFormatError, match="no such file"):
        read_archive(tmp_path / "missing.h5")


def test_writer_refuses_to_overwrite_and_checks_what_it_appends(tmp_path, rng):
    path = tmp_path / "a.h5"
    batch = _batch(rng)
    with ArchiveWriter(path, batch.cavities, batch.n_samples) as writer:
        writer.append(batch)
        with pytest.raises(ValueError, match="does not follow"):
            writer.append(batch)
        with pytest.raises(ValueError, match="does not fit"):
            writer.append(_batch(rng, n_cav=3))
    with pytest.raises(FileExistsError, match="overwrite"):
        ArchiveWriter(path, batch.cavities, batch.n_samples)
    assert archive_info(path).n_pulses == 3


def test_chunked_reading_equals_reading_whole(tmp_path, rng):
    path = tmp_path / "a.h5"
    batches = [_batch(rng, 5, 2, 16, first_id=100 * i) for i in range(4)]
    with ArchiveWriter(path, batches[0].cavities, 16, chunk_pulses=4) as writer:
        for b in batches:
            writer.append(b)
    whole, _ = read_archive(path)
    parts = [b for b, _ in iter_archive(path, chunk=7)]
    assert np.array_equal(np.concatenate([p.probe for p in parts]), whole.probe)


KILLED_WRITER = """
import sys, numpy as np
from socc import PulseBatch
from socc.io import ArchiveWriter
rng = np.random.default_rng(0)
with ArchiveWriter(PATH, ["C1", "C2"], 2000, overwrite=True, chunk_pulses=1) as writer:
    i = 0
    while True:
        data = np.full((1, 2, 2000), i, complex)
        writer.append(PulseBatch(data, data, sample_rate_hz=1e6, pulse_id=[i]))
        i += 1
        print(i, flush=True)
"""


def test_a_killed_writer_leaves_a_readable_file(tmp_path):
    path = tmp_path / "killed.h5"
    proc = subprocess.Popen([sys.executable, "-c", f"PATH = {str(path)!r}\n" + KILLED_WRITER],
                            stdout=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if line and int(line) >= 30:
                break
        else:
            pytest.fail("the writer did not get going within 60 s")
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    batch, _ = read_archive(path)
    assert batch.n_pulses >= 30
    # every pulse that is there is complete and in order
    assert np.array_equal(batch.pulse_id, np.arange(batch.n_pulses))
    assert np.array_equal(batch.probe[:, 0, -1].real, np.arange(batch.n_pulses))


def test_beam_current_events_and_the_coupler_truth_round_trip(tmp_path, rng):
    batch = _batch(rng, n_pulses=4, n_samples=20)
    beam = np.zeros((4, 20))
    beam[2:, 5:15] = 3.25
    batch = batch.replace(beam_current=beam)
    truth = _truth(rng, 4, 2)
    truth = Truth(**{**truth.__dict__, "external_q": rng.uniform(4e6, 5e6, (4, 2)), "beam_ma": beam.max(axis=1)})
    path = tmp_path / "beam.h5"
    with ArchiveWriter(path, batch.cavities, 20, truth=True, quench_limit=truth.quench_limit, beam=True) as writer:
        writer.append(batch, truth)
        writer.add_events([(int(batch.pulse_id[2]), batch.cavities[1], "qext-move")])
    with h5py.File(path) as f:   # the contract: float32 mA, (n_pulses, n_samples)
        assert f["beam_current"].dtype == np.float32 and f["beam_current"].shape == (4, 20)
    from socc.io import open_archive

    with open_archive(path) as archive:
        assert archive.info.has_beam and archive.info.has_events
        back = archive.batch()
        assert np.array_equal(back.beam_current, beam.astype(np.float32))
        assert archive.events() == [(int(batch.pulse_id[2]), batch.cavities[1], "qext-move")]
        again = archive.truth()
        assert np.array_equal(again.external_q, truth.external_q) and np.array_equal(again.beam_ma, truth.beam_ma)


def test_a_batch_with_beam_is_refused_by_an_archive_without_beam(tmp_path, rng):
    batch = _batch(rng, n_samples=20)
    batch = batch.replace(beam_current=np.ones((3, 20)))
    with ArchiveWriter(tmp_path / "a.h5", batch.cavities, 20) as writer:
        with pytest.raises(ValueError, match="without beam_current"):
            writer.append(batch)


def test_a_plain_h5py_archive_with_beam_current_is_read(tmp_path):
    path = tmp_path / "outside.h5"
    n, c, s = 3, 2, 12
    with h5py.File(path, "w") as f:
        f.attrs.update(format="socc-pulse-archive", version=1, sample_rate_hz=1e6, f0_hz=1.3e9,
                       cavities=np.array(["A", "B"], dtype=h5py.string_dtype()))
        for name in ("probe", "forward"):
            f[name] = np.ones((n, c, s), np.complex64)
        f["pulse_id"] = np.arange(n, dtype=np.int64)
        f["timestamp"] = np.arange(n, dtype=np.float64)
        f["beam_current"] = np.full((n, s), 2.0, np.float32)
        events = f.create_group("events")   # socc's optional operator events, plain h5py
        events["pulse_id"] = np.array([1], np.int64)
        events["cavity"] = np.array(["B"], dtype=h5py.string_dtype())
        events["kind"] = np.array(["qext-move"], dtype=h5py.string_dtype())
    batch, _ = read_archive(path)
    assert batch.has_beam and batch.beam_current.shape == (n, s)
    from socc.io import open_archive

    with open_archive(path) as archive:
        assert archive.events() == [(1, "B", "qext-move")]

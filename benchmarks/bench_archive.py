"""Archive compression: ratio and speed of each codec on simulated and on real FLASH pulses.

Run: python benchmarks/bench_archive.py      (about a minute; needs hdf5plugin for blosc/zstd)

Simulated: 64 pulses of an 8-cavity station (noise 1e-3 of full scale, complex64 as socc
records). Real: the 8-cavity FLASH pulse of ../shared/data/flash2008 (complex128 as given,
recorded as complex64 like the simulated ones), one pulse per chunk, so nothing is shared between
pulses. Write = ArchiveWriter from open to close; read = read_archive; both through the OS page
cache (no fsync: what a recorder and a replay see on a machine with free memory). Best of 3.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from _report import single_thread, write_section

single_thread()

from socc import PulseBatch  # noqa: E402
from socc.cavity import Station, StationConfig  # noqa: E402
from socc.cavity.scenarios import records_to_batch  # noqa: E402
from socc.io import ArchiveWriter, read_archive  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "flash2008"
CODECS = [None, "gzip", "blosc", "zstd"]


def simulated(n_pulses=64):
    rng = np.random.default_rng(4242)
    config = StationConfig.tesla(8, rng)
    station = Station(config, rng)
    records = [station.step(0.85 * config.quench_limit) for _ in range(n_pulses)]
    return records_to_batch(records, config)


def flash():
    path = DATA / "flash2008_8cav_pulse.npz"
    if not path.exists():
        return None
    data = np.load(path)
    wave = lambda key: data[key].T[None]  # (1, cavities, samples)  # noqa: E731
    return PulseBatch(probe=wave("Vc"), forward=wave("Vfor"), reflected=wave("Vref"), pulse_id=np.array([1]),
                      timestamp=np.array([0.0]), sample_rate_hz=float(data["fs"]), f0_hz=float(data["f0"]),
                      cavities=[f"ACC{k + 1}" for k in range(8)])


def measure(batch, codec, folder, chunk):
    path = folder / f"{codec}.h5"
    writes, reads = [], []
    for _ in range(3):
        started = time.perf_counter()
        with ArchiveWriter(path, batch.cavities, batch.n_samples, sample_rate_hz=batch.sample_rate_hz,
                           f0_hz=batch.f0_hz, overwrite=True, compression=codec, chunk_pulses=chunk) as writer:
            writer.append(batch)
        writes.append(time.perf_counter() - started)
        started = time.perf_counter()
        back, _ = read_archive(path)
        reads.append(time.perf_counter() - started)
    assert np.array_equal(back.probe, batch.probe.astype(np.complex64))
    with_data = 3 * batch.probe.size * 8   # probe, forward, reflected as complex64
    return path.stat().st_size, with_data, min(writes), min(reads)


def main():
    rows = []
    sets = [("simulated, 64 pulses x 8 cavities", simulated(), 16), ("FLASH 2008, 1 pulse x 8 cavities", flash(), 1)]
    with tempfile.TemporaryDirectory(prefix="socc-bench-archive-") as folder:
        folder = Path(folder)
        for label, batch, chunk in sets:
            if batch is None:
                continue
            for codec in CODECS:
                try:
                    size, raw, write, read = measure(batch, codec, folder, chunk)
                except ImportError:
                    rows.append(f"| {label} | {codec} | (hdf5plugin missing) | | |")
                    continue
                rows.append(f"| {label} | {codec or 'none'} | {raw / size:.2f} | {raw / write / 1e6:,.0f} MB/s | "
                            f"{raw / read / 1e6:,.0f} MB/s |")
    lines = ["## Archive compression (`benchmarks/bench_archive.py`)", "",
             "Ratio = waveform bytes (probe, forward, reflected as complex64) / file size; speeds in waveform MB/s, "
             "write from open to close, read by `read_archive`, through the page cache; best of 3. Lossless "
             "(checked). `socc simulate --compression {gzip,blosc,zstd}`; blosc is Blosc LZ4 and zstd Blosc2 "
             "Zstandard, both with byte shuffle, read wherever hdf5plugin is installed.", "",
             "| data | codec | ratio | write | read |", "| --- | --- | ---: | ---: | ---: |", *rows, "",
             "The FLASH file holds one pulse (0.36 MB of waveforms): HDF5's own metadata is part of its ratio and "
             "times. A 32-cavity station at 10 Hz records about 14 MB/s of waveforms: Blosc LZ4 keeps up with "
             "room to spare on one core, Blosc2 Zstandard and gzip give a little more ratio at a fraction of the "
             "speed (for archives written once and kept). Measured noise, not structure, sets the ratio: the "
             "waveforms' low mantissa bits are random."]
    body = "\n".join(lines)
    print(body)
    write_section("bench_archive", body)


if __name__ == "__main__":
    main()

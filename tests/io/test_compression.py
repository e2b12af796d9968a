"""Compressed archives: lossless for every codec, readable with hdf5plugin, and refused by name
where the codec is missing."""

import h5py
import numpy as np
import pytest

from socc.cli import main
from socc.errors import ArchiveFormatError
from socc.io import open_archive, read_archive


@pytest.mark.parametrize("codec", ["gzip", "blosc", "zstd"])
def test_every_codec_round_trips_the_waveforms_exactly(tmp_path, codec, capsys):
    if codec != "gzip":
        pytest.importorskip("hdf5plugin", reason="Blosc codecs need hdf5plugin")
    plain, packed = tmp_path / "plain.h5", tmp_path / f"{codec}.h5"
    for path, extra in ((plain, []), (packed, ["--compression", codec])):
        assert main(["simulate", "--cavities", "2", "--pulses", "20", "--seed", "5", "-o", str(path), *extra]) == 0
    a, _ = read_archive(plain)
    b, _ = read_archive(packed)
    for name in ("probe", "forward", "reflected"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    with h5py.File(packed, "r") as f:
        assert f["probe"].id.get_create_plist().get_nfilters() >= 1
    assert main(["info", str(packed)]) == 0


def test_a_codec_this_installation_lacks_is_named(tmp_path, monkeypatch):
    path = tmp_path / "gz.h5"
    assert main(["simulate", "--cavities", "1", "--pulses", "5", "-o", str(path), "--compression", "gzip"]) == 0
    monkeypatch.setattr(h5py.h5z, "filter_avail", lambda code: False)
    message = r"dataset 'probe' is compressed with shuffle \(HDF5 filter 2\).*pip install hdf5plugin"
    with pytest.raises(ArchiveFormatError, match=message):
        open_archive(path)

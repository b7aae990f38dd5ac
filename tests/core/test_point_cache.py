"""The PC2 point cache a bake writes: complete on disk, or the last complete one left in place."""

import numpy as np
import pytest

from deform_addon.core.point_cache import PC2Writer, read_pc2


def samples(count, n=4, offset=0.0):
    return [np.full((n, 3), offset + k, dtype=np.float32) for k in range(count)]


def test_a_written_cache_reads_back_with_its_header(tmp_path):
    path = tmp_path / "grid.pc2"
    with PC2Writer(str(path), 4, start_frame=3, n_samples=2) as cache:
        for sample in samples(2):
            cache.write(sample)
    header, read = read_pc2(path)
    assert (int(header["n_points"]), float(header["start_frame"]), int(header["n_samples"])) == (4, 3.0, 2)
    np.testing.assert_array_equal(read, np.stack(samples(2)))
    assert [p.name for p in tmp_path.iterdir()] == ["grid.pc2"]


def test_a_bake_that_fails_on_the_way_leaves_the_last_complete_cache(tmp_path):
    """A re-bake that stops (a frame not finite, an error) used to delete the good cache a Mesh Cache
    modifier was playing."""
    path = tmp_path / "grid.pc2"
    with PC2Writer(str(path), 4, 1, 3) as cache:
        for sample in samples(3):
            cache.write(sample)
    good = path.read_bytes()
    with pytest.raises(RuntimeError), PC2Writer(str(path), 4, 1, 3) as cache:
        cache.write(samples(1, offset=10.0)[0])
        raise RuntimeError("the second frame failed")
    assert path.read_bytes() == good
    assert [p.name for p in tmp_path.iterdir()] == ["grid.pc2"]  # no partial file left behind


def test_a_first_bake_that_fails_leaves_no_file(tmp_path):
    path = tmp_path / "grid.pc2"
    with pytest.raises(ValueError, match="has 4 points, not 5"), PC2Writer(str(path), 4, 1, 2) as cache:
        cache.write(np.zeros((5, 3)))
    assert not list(tmp_path.iterdir())

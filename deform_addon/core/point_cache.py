"""The PC2 point cache (what Blender's Mesh Cache modifier and most exporters read), written with numpy.

Layout, little-endian: ``b"POINTCACHE2\\0"``, int32 version 1, int32 point count, float32 start
frame, float32 sample rate, int32 sample count, then every sample's ``(n, 3)`` float32 positions.
"""

import os

import numpy as np

HEADER = np.dtype(
    [
        ("magic", "S12"),
        ("version", "<i4"),
        ("n_points", "<i4"),
        ("start_frame", "<f4"),
        ("sample_rate", "<f4"),
        ("n_samples", "<i4"),
    ]
)
MAGIC = b"POINTCACHE2\0"


class PC2Writer:
    """Write a PC2 file one sample at a time: ``with PC2Writer(path, n, start, samples) as w: w.write(P)``.

    The samples go to a file beside ``path``, which replaces it once all ``n_samples`` are written;
    a writer closed before that (an error on the way) removes it. So a cache on disk is always
    complete, and a bake that fails leaves the last good one at ``path`` (a Mesh Cache modifier
    playing it goes on playing it).
    """

    def __init__(self, path, n_points, start_frame, n_samples, sample_rate=1.0):
        self.path, self.n_points, self.n_samples = path, int(n_points), int(n_samples)
        self.written = 0
        header = np.array([(MAGIC, 1, self.n_points, start_frame, sample_rate, self.n_samples)], dtype=HEADER)
        self._partial = f"{path}.{os.getpid()}.partial"
        self._file = open(self._partial, "wb")  # noqa: SIM115 - closed in close()
        self._file.write(header.tobytes())

    def write(self, positions):
        """Append one sample, ``(n_points, 3)`` positions (rounded to float32)."""
        sample = np.ascontiguousarray(positions, dtype="<f4")
        if sample.shape != (self.n_points, 3):
            raise ValueError(f"A sample of this cache has {self.n_points} points, not {len(sample)}.")
        self._file.write(sample.tobytes())
        self.written += 1

    def close(self):
        self._file.close()
        try:
            if self.written == self.n_samples:
                os.replace(self._partial, self.path)
        finally:
            if os.path.exists(self._partial):  # incomplete, or the replace failed (a file locked on Windows)
                os.remove(self._partial)

    def __enter__(self):
        return self

    def __exit__(self, *_exc):
        self.close()


def read_pc2(path):
    """Return ``(header record, (n_samples, n_points, 3) float32 positions)`` of a PC2 file."""
    with open(path, "rb") as file:
        data = file.read()
    header = np.frombuffer(data[: HEADER.itemsize], dtype=HEADER)[0]
    if header["magic"] != MAGIC.rstrip(b"\0") and header["magic"] != MAGIC:
        raise ValueError(f"{path} is not a PC2 point cache.")
    samples = np.frombuffer(data[HEADER.itemsize :], dtype="<f4")
    return header, samples.reshape(int(header["n_samples"]), int(header["n_points"]), 3)

"""What ``make`` installs is what the suite runs: the compiled loops of ``core.kernels``, for real.

Not skipped without numba (``test_core_kernels`` is, as a whole): this is the test that fails then.
"""

from deform_addon.core import kernels


def test_numba_is_installed_where_make_installs_it():
    """Every requirements file pins numba, so the suite runs the compiled path (and test_core_kernels)."""
    assert kernels.decoder() is not None and kernels.rigid_fit() is not None
    assert kernels.describe().startswith("detail decode and rigid fit compiled by numba ")

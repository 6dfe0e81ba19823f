import os
import sys

# Let tests import the NumPy reference that sits beside them.
sys.path.insert(0, os.path.dirname(__file__))


def pytest_collection_modifyitems(config, items):
    """Tests marked `cuda` are skipped where warp finds no CUDA device."""
    import pytest

    cuda = [item for item in items if item.get_closest_marker("cuda")]
    if not cuda:
        return
    import warp as wp

    wp.init()
    if not wp.is_cuda_available():
        skip = pytest.mark.skip(reason="needs a CUDA device")
        for item in cuda:
            item.add_marker(skip)

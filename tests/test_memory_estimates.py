"""The memory guard's estimates hold: measured peak resident memory within 25 % of the estimate.

Measured in fresh processes by ``scripts/check_memory.py`` (``VmHWM``: it sees numba's
allocations, which ``tracemalloc`` does not), after a warm-up on the small and the large input and a
reset of the peak counter, for a 400^3 visual hull, SGM on a
1200x900 pair with 160 disparities, and a TSDF of 8 views at 2 mm voxels.
"""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "check_memory.py"


def _script():
    spec = importlib.util.spec_from_file_location("check_memory", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
@pytest.mark.parametrize("case", ["carving", "sgm", "tsdf"])
def test_estimate_within_25_percent_of_measured_peak(case):
    m = _script().measure(case)
    assert m["estimate"] > 100 * 2**20, m  # large enough to measure against the process's own noise
    assert 0.75 <= m["ratio"] <= 1.25, m

"""The bindings' contract: python/fleetslam/_native.pyi matches the built module
(every name, signature, default and class flag), as mypy's stubtest sees it."""

import subprocess
import sys

import pytest


def test_the_stub_matches_the_built_module():
    pytest.importorskip("mypy", reason="the stub check needs mypy (pip install \".[test]\")")
    r = subprocess.run([sys.executable, "-m", "mypy.stubtest", "fleetslam._native"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]

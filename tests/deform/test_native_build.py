"""The native kernel builds wherever its prerequisites hold (test_native.py skips otherwise, so a
broken build would hide there as skips)."""

import os
import platform
import subprocess
import sys

import jax
import pytest

from jaxface.deform import native


def _prerequisites() -> str | None:
    """Why the kernel is not expected to build here, or None."""
    if os.environ.get("JAXFACE_NATIVE", "1").strip().lower() in ("0", "false", "no", "off"):
        return "disabled by JAXFACE_NATIVE"
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return f"not x86-64 ({platform.machine()})"
    try:
        with open("/proc/cpuinfo") as fh:
            flags = next((ln.split() for ln in fh if ln.startswith("flags")), [])
    except OSError:
        return "no /proc/cpuinfo"
    if not {"avx2", "fma"} <= set(flags):
        return "no AVX2/FMA"
    if native._compiler() is None:
        return "no C++ compiler"
    if jax.default_backend() != "cpu":
        return f"backend {jax.default_backend()}"
    return None


def test_native_kernel_builds_where_it_should():
    why = _prerequisites()
    if why:
        pytest.skip(f"the native kernel is not expected here: {why}")
    assert native.available(), native.status()


def test_python_m_jaxface_native_prints_the_path():
    r = subprocess.run([sys.executable, "-m", "jaxface.deform.native"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(("native (", "xla (")), r.stdout

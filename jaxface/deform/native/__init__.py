"""The native apply kernel (CPU): one pass from marker motion to interleaved (T, V, 3) vertices.

XLA:CPU computes ``base + W D_t`` for a chunk as one GEMM with a (3 Tc, V) result and then
interleaves x, y, z into (Tc, V, 3) in a separate fusion that runs on one thread; on a 2-core
machine that interleave and the extra pass over memory cost as much as half the GEMM. The
kernel in ``deform.cc`` keeps 16-vertex panels of the operator in registers for two frames at a
time and interleaves in registers before the store, on every core.

It is compiled at first use with the system C++ compiler (``c++ -O3 -march=native``, about 3 s)
against XLA's FFI headers shipped in jaxlib, cached under ``~/.cache/jaxface/native`` (or
``$JAXFACE_NATIVE_CACHE``) keyed by the source, the jaxlib version, the compiler and the CPU,
and registered as XLA FFI targets called from inside the jitted whole-take functions of
:mod:`jaxface.deform.reconstructor`:

* ``jaxface_deform_buffer`` writes into a donated device buffer (aliased in place);
* ``jaxface_deform_host`` writes straight into the caller's C-contiguous float32 numpy array,
  whose address travels as an operand (CPU only; the Python side checks shape, dtype, layout
  and size, keeps the array alive and waits for the call);
* ``jaxface_blend_host`` does the same with a blendshape solve's ``B w_t`` added in the same
  accumulators (the deltas packed by :func:`pack_deltas`): a solve's dense frames in one pass;
* ``jaxface_cross_linear`` computes the per-frame cross map for the linear kernel (the default
  cross kernel), vectorised over the centres, on every core.

Without a compiler, on a CPU other than x86-64 with AVX2 and FMA (the register tiling needs
256-bit FMA units; elsewhere GCC's lowering was slower than XLA), on a platform other than the
CPU, or with ``JAXFACE_NATIVE=0``, jaxface uses the pure-XLA path, which gives the same numbers
(to float32 rounding: the sums run in another order). :func:`status` says which is in use and
why.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import pathlib
import platform
import shutil
import subprocess
import sys
import tempfile
import threading

import numpy as np

SOURCE = pathlib.Path(__file__).with_name("deform.cc")
#: the library's sources: the apply kernels, and the solve's weight iterations
#: (``jaxface_admm``, :mod:`jaxface.solve.admm`), whose stage sits above this one
SOURCES = (SOURCE, pathlib.Path(__file__).parents[2] / "solve" / "admm.cc")
PANEL = 16  # vertices per operator panel (deform.cc)

_lock = threading.Lock()
_state: dict = {}


def _cache_dir() -> pathlib.Path:
    env = os.environ.get("JAXFACE_NATIVE_CACHE")
    if env:
        return pathlib.Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "jaxface" / "native"


def _cpu_signature() -> str:
    """What ``-march=native`` depends on (a library built on another CPU may not run here)."""
    sig = [platform.machine()]
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith(("model name", "flags", "Features")):
                    sig.append(line.strip())
                if len(sig) >= 3:
                    break
    except OSError:
        sig.append(platform.processor())
    return "\n".join(sig)


def _compiler() -> str | None:
    for cand in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        found = shutil.which(cand) if cand else None
        if found:
            return found
    return None


def _build() -> pathlib.Path:
    """Compile :data:`SOURCES` into one library (once per source, jaxlib, compiler and CPU);
    returns the library. Processes that need the same library at once build it once: the
    others wait for it (a test run's workers, a batch's)."""
    import jaxlib

    if platform.machine().lower() not in ("x86_64", "amd64"):
        raise RuntimeError(f"the kernel is written for x86-64 (AVX2, FMA); this CPU is "
                           f"{platform.machine()}")
    cxx = _compiler()
    if cxx is None:
        raise RuntimeError("no C++ compiler found (set CXX, or install g++ or clang++)")
    key = hashlib.sha256(b"\0".join([
        *(p.read_bytes() for p in SOURCES), jaxlib.__version__.encode(), cxx.encode(),
        _cpu_signature().encode(), sys.platform.encode()])).hexdigest()[:20]
    d = _cache_dir()
    lib = d / f"deform-{key}.so"
    if lib.exists():
        return lib
    d.mkdir(parents=True, exist_ok=True)
    with _exclusive(d / f"deform-{key}.lock"):
        if not lib.exists():  # built by another process meanwhile otherwise
            _compile(cxx, lib)
    return lib


@contextlib.contextmanager
def _exclusive(path: pathlib.Path):
    """An advisory lock on ``path`` held for the block (none where fcntl is missing)."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _compile(cxx: str, lib: pathlib.Path) -> None:
    """Each source compiled in its own process, at once, then linked into ``lib``."""
    import jax.ffi

    tmp = tempfile.mkdtemp(prefix=lib.name + ".", dir=lib.parent)
    flags = ["-O3", "-march=native", "-fno-math-errno", "-std=c++17", "-fPIC", "-w",
             "-I", jax.ffi.include_dir()]
    try:
        objs = [os.path.join(tmp, f"{i}.o") for i in range(len(SOURCES))]
        jobs = [(src, subprocess.Popen([cxx, *flags, "-c", "-o", obj, str(src)], text=True,
                                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
                for src, obj in zip(SOURCES, objs, strict=True)]
        errors = [(src, job.communicate(timeout=300)[1], job.returncode) for src, job in jobs]
        for src, err, rc in errors:
            if rc != 0:
                raise RuntimeError(f"compiling {src.name} failed ({cxx} {' '.join(flags)} -c "
                                   f"{src}):\n{err.strip()[-2000:]}")
        out = os.path.join(tmp, "lib.so")
        r = subprocess.run([cxx, "-shared", "-o", out, *objs, "-pthread"], capture_output=True,
                           text=True, timeout=300)
        if r.returncode != 0:
            raise RuntimeError(f"linking {lib.name} failed:\n{r.stderr.strip()[-2000:]}")
        os.replace(out, lib)  # atomic
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _load() -> dict:
    """Build (if needed), load and register the FFI targets; the outcome is kept."""
    with _lock:
        if _state:
            return _state
        if os.environ.get("JAXFACE_NATIVE", "1").strip().lower() in ("0", "false", "no", "off"):
            _state.update(ok=False, reason="disabled by JAXFACE_NATIVE=0")
            return _state
        try:
            import jax
            import jax.ffi

            if jax.default_backend() != "cpu":
                raise RuntimeError(f"the default backend is {jax.default_backend()!r}, not cpu")
            path = _build()
            lib = ctypes.CDLL(str(path))
            for name, sym in (("jaxface_deform_buffer", "JaxfaceDeformBuffer"),
                              ("jaxface_deform_host", "JaxfaceDeformHost"),
                              ("jaxface_blend_host", "JaxfaceBlendHost"),
                              ("jaxface_admm", "JaxfaceAdmm"),
                              ("jaxface_cross_linear", "JaxfaceCrossLinear")):
                jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(lib, sym)),
                                            platform="cpu")
            _state.update(ok=True, reason=f"native kernel {path}", lib=lib, path=str(path))
        except Exception as exc:  # any failure: fall back to the XLA path
            _state.update(ok=False, reason=f"{type(exc).__name__}: {exc}")
        return _state


def available() -> bool:
    """Whether the native kernel is built and registered (builds it on first call)."""
    return bool(_load()["ok"])


def status() -> str:
    """One line: which apply path jaxface uses and why."""
    s = _load()
    return ("native" if s["ok"] else "xla") + f" ({s['reason']})"


def threads() -> int:
    """Threads per kernel call: the CPUs this process may run on, or ``JAXFACE_NATIVE_THREADS``
    (read when a function is traced: set it before the first reconstruction)."""
    env = os.environ.get("JAXFACE_NATIVE_THREADS", "").strip()
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise ValueError(f"JAXFACE_NATIVE_THREADS: expected a thread count, got {env!r}") \
                from None
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # macOS
        return max(1, os.cpu_count() or 1)


def pack_operator(WT) -> np.ndarray:
    """(M, V) operator -> (P, M, 16) panels of 16 vertices, zero padded (float32)."""
    WT = np.asarray(WT, np.float32)
    M, V = WT.shape
    P = -(-V // PANEL)
    Wp = np.zeros((M, P * PANEL), np.float32)
    Wp[:, :V] = WT
    return np.ascontiguousarray(Wp.reshape(M, P, PANEL).transpose(1, 0, 2))


def pack_deltas(deltas) -> np.ndarray:
    """(K, V, 3) blendshape deltas -> (P, K, 3, 16) panels of 16 vertices, zero padded
    (float32): a panel's x, y and z rows of every shape, for :func:`blend_into_host`."""
    B = np.asarray(deltas, np.float32)
    K, V, _ = B.shape
    P = -(-V // PANEL)
    Bp = np.zeros((K, P * PANEL, 3), np.float32)
    Bp[:, :V] = B
    return np.ascontiguousarray(Bp.reshape(K, P, PANEL, 3).transpose(1, 0, 3, 2))


def pack_base(base):
    """(V, 3) base positions -> (P, 3, 16) panels (inside jit)."""
    import jax.numpy as jnp

    V = base.shape[0]
    P = -(-V // PANEL)
    b = jnp.pad(base, ((0, P * PANEL - V), (0, 0)))
    return jnp.swapaxes(b.reshape(P, PANEL, 3), 1, 2)


def deform_into_buffer(buf, Wp, base, D, n, R, tr, *, head: bool):
    """Inside jit: rows [0, n) of the donated ``buf`` (Tb, V, 3) <- base + W D_t (+ head)."""
    import jax
    import jax.numpy as jnp

    call = jax.ffi.ffi_call("jaxface_deform_buffer",
                            jax.ShapeDtypeStruct(buf.shape, buf.dtype),
                            input_output_aliases={0: 0}, vmap_method="sequential")
    R, tr = _head_operands(R, tr, head)
    return call(buf, Wp, pack_base(base), D, jnp.asarray(n, jnp.int32).reshape(()), R, tr,
                head=np.int32(head), nthreads=np.int32(threads()))


def deform_into_host(address, Wp, base, D, n, R, tr, *, n_vertices: int, head: bool):
    """Inside jit: writes rows [0, n) of the (rows, V, 3) float32 host array described by
    ``address`` (a (3,) uint32 operand from :func:`host_address`: low and high word of the
    address, rows); returns n (int32) once written."""
    import jax
    import jax.numpy as jnp

    # no has_side_effect: the result (returned by the caller's jit) keeps the call alive, and
    # an error stays with this call instead of JAX's runtime tokens
    call = jax.ffi.ffi_call("jaxface_deform_host", jax.ShapeDtypeStruct((), jnp.int32),
                            vmap_method="sequential")
    R, tr = _head_operands(R, tr, head)
    return call(Wp, pack_base(base), D, jnp.asarray(n, jnp.int32).reshape(()), R, tr, address,
                head=np.int32(head), nthreads=np.int32(threads()),
                n_vertices=np.int64(n_vertices))


def blend_into_host(address, Wp, base, D, Bp, w, n, *, n_vertices: int):
    """Inside jit: rows [0, n) of the host array ``address`` describes <- base + W D_t
    + B w_t (a solve's dense frames in one pass): ``Bp`` the deltas from :func:`pack_deltas`,
    ``w`` (rows, K) the weights. Returns n (int32) once written."""
    import jax
    import jax.numpy as jnp

    call = jax.ffi.ffi_call("jaxface_blend_host", jax.ShapeDtypeStruct((), jnp.int32),
                            vmap_method="sequential")
    R, tr = _head_operands(None, None, False)
    return call(Wp, pack_base(base), D, jnp.asarray(n, jnp.int32).reshape(()), R, tr, Bp,
                jnp.asarray(w, jnp.float32), address, nthreads=np.int32(threads()),
                n_vertices=np.int64(n_vertices))


def cross_linear(cm, A, n):
    """Inside jit: the linear-kernel cross map D (Tb, M, 3) = g(A) - g(A_0) for rows [0, n)
    of A (missing markers already at their neutral position); rows >= n are zero."""
    import jax
    import jax.numpy as jnp

    call = jax.ffi.ffi_call("jaxface_cross_linear", jax.ShapeDtypeStruct(A.shape, jnp.float32),
                            vmap_method="sequential")

    def f(x):
        return jnp.asarray(x, jnp.float32)

    return call(f(A), f(cm.a0), f(cm.shift), f(cm.inv_scale), f(cm.centers_n), f(cm.phi0),
                f(cm.lam), f(cm.lin), f(cm.kscale), jnp.asarray(n, jnp.int32).reshape(()),
                nthreads=np.int32(threads()))


def _head_operands(R, tr, head):
    import jax.numpy as jnp

    if head:
        return R.astype(jnp.float32), tr.astype(jnp.float32)
    return jnp.zeros((1, 3, 3), jnp.float32), jnp.zeros((1, 3), jnp.float32)


def host_address(arr: np.ndarray) -> np.ndarray:
    """The (3,) uint32 operand for a C-contiguous float32 (rows, V, 3) array: the low and high
    word of its data address and its number of rows (checked by the kernel)."""
    a = int(arr.ctypes.data)
    return np.array([a & 0xFFFFFFFF, a >> 32, arr.shape[0]], np.uint32)

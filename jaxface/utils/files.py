"""Files in, safely: inputs checked before they are read (see :mod:`jaxface.utils.outputs`
for the outputs).

* **Inputs** (:func:`check_input`): only regular files are read (a FIFO or a device such as
  ``/dev/zero`` would block or never end), and a file larger than the input limit is refused
  before anything is allocated. The limit is ``$JAXFACE_MAX_INPUT_MB`` (default 4096 MB) or the
  ``max_bytes`` a caller passes.
* **Coordinates** (:func:`clean_coordinates`): a marker sample that is not finite, or farther
  than ``$JAXFACE_MAX_COORDINATE_M`` (default 100 m, converted to the take's units) from the
  origin, is treated as missing, with a warning that counts them. Such values come from a
  corrupt cell or a tracker's sentinel (``1e30``); squared in float32 they would overflow and
  turn a whole output frame into NaN.
"""


from __future__ import annotations

import os
import stat
import warnings

import numpy as np

from ..errors import FileFormatError, JaxfaceError

DEFAULT_MAX_INPUT_MB = 4096
DEFAULT_MAX_COORDINATE_M = 100.0


def max_input_bytes() -> int:
    """The input size limit in bytes: ``$JAXFACE_MAX_INPUT_MB`` (default 4096 MB)."""
    raw = os.environ.get("JAXFACE_MAX_INPUT_MB", "")
    if not raw:
        return DEFAULT_MAX_INPUT_MB << 20
    try:
        mb = float(raw)
    except ValueError:
        mb = -1.0
    if not mb > 0:
        raise JaxfaceError(f"JAXFACE_MAX_INPUT_MB: expected a size in MB > 0, got {raw!r}")
    return int(mb * (1 << 20))


def max_coordinate_m() -> float:
    """The coordinate bound in metres: ``$JAXFACE_MAX_COORDINATE_M`` (default 100)."""
    raw = os.environ.get("JAXFACE_MAX_COORDINATE_M", "")
    if not raw:
        return DEFAULT_MAX_COORDINATE_M
    try:
        m = float(raw)
    except ValueError:
        m = -1.0
    if not (m > 0 and np.isfinite(m)):
        raise JaxfaceError(f"JAXFACE_MAX_COORDINATE_M: expected a distance in metres > 0, "
                           f"got {raw!r}")
    return m


def check_input(path, what: str = "input", *, max_bytes: int | None = None) -> int:
    """Check that ``path`` is a readable regular file within the size limit; returns its size.

    Raises :class:`JaxfaceError` (not found, a folder) or :class:`FileFormatError` (a FIFO,
    socket or device; larger than the limit)."""
    path = os.fspath(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise JaxfaceError(f"{what}: file not found: {path}") from None
    except OSError as exc:
        raise JaxfaceError(f"{what}: cannot read {path} ({one_line(exc)})") from None
    if stat.S_ISDIR(st.st_mode):
        raise JaxfaceError(f"{what}: expected a file, got a folder: {path}")
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else
                "a socket" if stat.S_ISSOCK(st.st_mode) else "a device")
        raise FileFormatError(f"{what}: expected a regular file, got {kind}: {path}")
    limit = max_input_bytes() if max_bytes is None else int(max_bytes)
    if st.st_size > limit:
        raise FileFormatError(
            f"{what}: {path} is {st.st_size / 2**20:,.0f} MB, above the input limit of "
            f"{limit / 2**20:,.0f} MB (raise it with JAXFACE_MAX_INPUT_MB)")
    return st.st_size


_WIDE = ((b"\xff\xfe\0\0", "UTF-32"), (b"\0\0\xfe\xff", "UTF-32"), (b"\xff\xfe", "UTF-16"),
         (b"\xfe\xff", "UTF-16"))


def _refuse_not_text(start: bytes, path, what: str, expected: str) -> None:
    """Refuse a file whose first bytes ``start`` are UTF-16/32 text (by their byte-order mark)
    or hold a NUL byte (binary)."""
    for bom, enc in _WIDE:
        if start.startswith(bom):
            raise FileFormatError(f"{what}: {path} is {enc} text, expected UTF-8 (save it as "
                                  "UTF-8)")
    if b"\0" in start[:65536]:
        raise FileFormatError(f"{what}: {path} is a binary file, expected {expected}")


def refuse_binary(path, what: str, expected: str = "text") -> None:
    """Refuse a file that is not UTF-8 text by its first 64 KB, before reading it all."""
    with open(path, "rb") as fh:
        _refuse_not_text(fh.read(65536), path, what, expected)


def read_text(path, what: str = "input", encoding: str = "utf-8") -> str:
    """The text of a checked input file; a file that is not text is a clear error."""
    path = os.fspath(path)
    check_input(path, what)
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as exc:
        raise FileFormatError(f"{what}: cannot read {path} ({one_line(exc)})") from None
    _refuse_not_text(raw, path, what, "text")
    try:
        return raw.decode(encoding)
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"{what}: {path} is not {encoding.upper()} text (byte "
                              f"{exc.start}: {raw[exc.start:exc.start + 1]!r})") from None


def check_elements(shape, itemsize: int, what: str) -> None:
    """Refuse a declared array (from a file's header) larger than the input limit."""
    n = 1
    for s in shape:
        n *= max(0, int(s))
    limit = max_input_bytes()
    if n * itemsize > limit:
        raise FileFormatError(
            f"{what}: declares {' x '.join(str(int(s)) for s in shape)} values "
            f"({n * itemsize / 2**20:,.0f} MB), above the input limit of {limit / 2**20:,.0f} MB "
            "(raise it with JAXFACE_MAX_INPUT_MB)")


def clean_coordinates(markers: np.ndarray, units: str, source: str) -> np.ndarray:
    """(T, M, 3) float coordinates with every sample that is not finite or beyond the bound
    set to NaN (a warning counts them); returns float32."""
    from ..units import scale_factor

    m = np.asarray(markers)
    if np.iscomplexobj(m):
        raise FileFormatError(f"{source}: expected real coordinates, got complex values")
    m = m.astype(np.float64, copy=False)
    try:
        bound = max_coordinate_m() * scale_factor("m", units)
    except JaxfaceError:
        bound = np.inf  # unknown units are reported by the reader
    with np.errstate(over="ignore"):  # beyond float32: inf, treated as missing below
        out = m.astype(np.float32)
    with np.errstate(invalid="ignore"):  # inf, beyond the bound, or beyond float32
        bad = (np.isinf(m) | (np.abs(m) > bound) | np.isinf(out)).any(axis=-1)
    if bad.any():
        out[bad] = np.nan
        t, k = np.argwhere(bad)[0]
        warnings.warn(
            f"{source}: {int(bad.sum())} marker sample(s) not finite or farther than "
            f"{max_coordinate_m():g} m from the origin (first: frame {int(t)}, marker {int(k)}) "
            "were treated as missing (JAXFACE_MAX_COORDINATE_M sets the bound)",
            stacklevel=3)
    return out


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (h5py and OS errors can span several)."""
    if isinstance(exc, OSError) and exc.strerror:
        msg = f"{exc.strerror}: {exc.filename}" if exc.filename else exc.strerror
    else:
        msg = str(exc) or type(exc).__name__
    msg = " ".join(msg.split())
    if not msg.isprintable():  # a file's control bytes never reach the terminal raw
        msg = "".join(c if c.isprintable() else repr(c)[1:-1] for c in msg)
    return msg


def read_json(path, what: str = "input"):
    """A checked input file parsed as JSON; every failure a :class:`FileFormatError`."""
    import json

    path = os.fspath(path)
    text = read_text(path, what)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileFormatError(f"{what}: {path} is not valid JSON ({exc})") from None
    except RecursionError:
        raise FileFormatError(f"{what}: {path}: JSON nested too deeply") from None


def read_in_child(code: str, path: str, what: str, timeout: float = 600.0) -> dict:
    """Run reader ``code`` (Python, given ``sys.argv[1:] = [path, out.npz]``) in a child
    process and return the arrays it saved. A library reader that crashes on a corrupt file
    (VTK, ezc3d: segmentation faults), hangs or logs to the terminal ends here as one
    :class:`FileFormatError` naming the file. The child stays for the next file
    (:mod:`jaxface.utils.child`)."""
    import tempfile

    from .child import ChildCrash, ChildTimeout, run_reader

    with tempfile.TemporaryDirectory(prefix="jaxface-read-") as d:
        out = os.path.join(d, "out.npz")
        try:
            ok, log = run_reader(code, os.path.abspath(path), out, timeout)
        except ChildTimeout:
            raise FileFormatError(f"{path}: reading the {what} took over {timeout:g} s (a "
                                  "corrupt file?)") from None
        except ChildCrash as exc:
            rc = exc.args[0]
            why = f"the reader crashed (signal {-rc})" if rc < 0 else f"exit status {rc}"
            raise FileFormatError(f"{path}: not a readable {what} ({why})") from None
        if not ok or not os.path.exists(out):
            lines = [ln.strip() for ln in log.splitlines() if ln.strip()]
            why = lines[-1] if lines else "the reader saved nothing"
            raise FileFormatError(f"{path}: not a readable {what} ({why[:300]})")
        with np.load(out, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}

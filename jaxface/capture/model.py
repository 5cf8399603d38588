"""A marker-space model of the actor: the low-rank structure of every marker's trajectory in
the head frame, learned from the take itself (gaps and all), used to fill long gaps.

The model is probabilistic PCA of the stacked coordinates ``x_t`` (3M,) of a stabilised take:
``x = mean + U c + noise``, with ``c ~ N(0, diag(s^2))``. Its gaps are first imputed (a time
interpolation, then the conditional mean of a rank-K PCA of the rows as imputed so far, until
they settle); from there EM for PPCA with missing values and the posterior covariance
(:mod:`jaxface.capture.ppca`) learns 40 components with the noise variance held at 1 % of a
coordinate's variance. That noise is the ridge of every conditional: with the small noise a
PCA leaves over, a gap's estimate trusts every other marker's every wobble and misses by
1.2-1.9x as much on gaps of 2-5 s (benchmarks/gaps.py). Every step costs a K x K solve per
pattern of markers seen, and the fit learns from at most 2,000 frames spread over the take,
so its cost does not grow with the take; the fill is linear in the gaps.

A frame's missing coordinates are their conditional mean given the coordinates present in
that frame (a K x K solve per frame with a gap, batched). The fill then adds a correction that
is linear over the gap and meets the marker's own samples at both ends: the model's error
changes slowly, so its offset at the gap's edges is the best guess of its offset near them,
fading toward the model alone with a time constant of 2 s inside long gaps (the
distance-weighted fill of Gløersen & Federolf 2016 lacks this, and misses by the model's bias
at the edges). Each filled sample gets an expected error from the model's posterior
variance and the length of the gap.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..errors import JaxfaceError
from .ppca import conditional as _conditional
from .ppca import em_ppca
from .ppca import imputed as _imputed
from .ppca import pattern_inverses as _pattern_inverses
from .take import Take, runs

#: the fill's model has this many components, and a noise variance of RIDGE times the mean
#: variance of a coordinate: the ridge of every conditional (benchmarks/gaps.py)
MAX_RANK = 40
RIDGE = 0.01
#: ``ridge=None`` (a labelling template): the rank keeps this fraction of the variance, at
#: most TEMPLATE_RANK components, and the noise is the variance left over
ENERGY = 0.999
TEMPLATE_RANK = 24
#: a gap is filled trusting each other marker by exp(-d^2 / (2 L^2)) of its distance d (mm)
#: to the missing one (None: every marker alike)
LOCALITY_MM = 25.0
#: the model's offset from the marker is measured over up to this many samples at each edge
EDGE_FRAMES = 1
#: and fades toward the model alone with this time constant (s) inside long gaps (None: a
#: straight line between the edges)
DECAY_S = 2.0
#: the fit learns from at most this many frames, spread evenly over the takes (linear in T
#: beyond: only the fill then visits every frame); a marker seen in fewer than RARE_ROWS of
#: them learns from the frames that see it too
FIT_FRAMES = 2000
RARE_ROWS = 10
#: a take's own model learns the markers it sees in at least this many frames
MIN_SEEN = 10
#: EM iterations of the fit (it stops earlier when the filled values settle)
ITERATIONS = 20
#: iterations of the imputation the EM starts from, and of the template's model (each stops
#: earlier when the imputed values settle)
START_ITERATIONS = 10
TEMPLATE_ITERATIONS = 60


@dataclass(frozen=True, eq=False)
class MarkerModel:
    """A PPCA model of a marker set in the head frame (see the module's docstring)."""

    names: tuple[str, ...]
    mean: np.ndarray  # (3M,) float64
    basis: np.ndarray  # (3M, K) orthonormal columns
    scale: np.ndarray  # (K,) standard deviation of each component's coefficient
    noise: float  # residual standard deviation per coordinate (take units)
    units: str
    frames: int = 0  # frames it was learned from

    @property
    def rank(self) -> int:
        return int(self.basis.shape[1])

    def __repr__(self) -> str:
        return (f"MarkerModel({len(self.names)} markers, rank {self.rank}, noise "
                f"{self.noise:.3g} {self.units}, {self.frames} frames)")

    def save(self, path: str | os.PathLike) -> None:
        from ..utils.outputs import atomic_output

        with atomic_output(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, names=np.array(self.names), mean=self.mean, basis=self.basis,
                     scale=self.scale, noise=np.float64(self.noise), units=np.array(self.units),
                     frames=np.int64(self.frames), kind=np.array("jaxface-marker-model"))

    def predict(self, X: np.ndarray, present: np.ndarray, variance: bool = True,
                chunk: int = 2048) -> tuple[np.ndarray, np.ndarray | None]:
        """Conditional means of every coordinate of frames ``X`` (T, M, 3) given the samples
        ``present`` (T, M), and (``variance``) their posterior standard deviation per marker
        (T, M), in blocks of ``chunk`` frames."""
        X = np.asarray(X, np.float64)
        T, M, _ = X.shape
        present = np.asarray(present, bool)
        pred = np.empty((T, M, 3))
        sd = np.empty((T, M)) if variance else None
        for a in range(0, T, chunk):
            p, v = _conditional(self.mean, self.basis, self.scale**2, self.noise**2,
                                X[a:a + chunk].reshape(-1, 3 * M),
                                np.repeat(present[a:a + chunk], 3, axis=1), variance)
            pred[a:a + chunk] = p.reshape(-1, M, 3)
            if variance:
                sd[a:a + chunk] = np.sqrt(v.reshape(-1, M, 3).sum(2))
        return pred, sd


def marker_conditional(model, X, obs, m, trust, chunk: int = 4096):
    """The conditional mean (n, 3) of marker ``m`` in rows X (n, D) given ``obs``, and its
    posterior standard deviation (n,).

    Rows that see the same coordinates share one posterior precision ``A``: it is built and
    inverted once per distinct pattern (a gap's frames mostly share one), and each row's mean
    is its pattern's inverse times its own right-hand side, in blocks of ``chunk`` rows."""
    U, mean = model.basis, model.mean
    n2 = max(float(model.noise) ** 2, 1e-12)
    Um = U[3 * m:3 * m + 3]  # (3, K)
    Ainv, inv = _pattern_inverses(U, model.scale**2, n2, obs, trust, chunk)
    var = np.einsum("ak,pkl,al->p", Um, Ainv, Um)  # trace(U_m A^-1 U_m^T) per pattern
    Xc = np.where(obs, X - mean, 0.0) * (1.0 if trust is None else trust[None])
    b = (Xc @ U) / n2  # (n, K)
    P = np.empty((len(X), 3))
    for a in range(0, len(X), chunk):
        c = np.einsum("nkl,nl->nk", Ainv[inv[a:a + chunk]], b[a:a + chunk])
        P[a:a + chunk] = c @ Um.T + mean[3 * m:3 * m + 3]
    S = np.sqrt(np.maximum(var[inv], 0.0) + 3 * n2)
    return P, S


def load_model(path: str | os.PathLike) -> MarkerModel:
    """A model saved by :meth:`MarkerModel.save`."""
    from ..utils.files import check_input

    check_input(path, "marker model")
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["kind"]) != "jaxface-marker-model":
                raise KeyError("kind")
            return MarkerModel(tuple(str(n) for n in z["names"]), z["mean"], z["basis"],
                               z["scale"], float(z["noise"]), str(z["units"]), int(z["frames"]))
    except (KeyError, ValueError, OSError) as exc:
        raise JaxfaceError(f"marker model: {os.fspath(path)} is not a jaxface marker model "
                           f"({exc})") from None


def _interpolated(X: np.ndarray, miss: np.ndarray) -> np.ndarray:
    """Gaps filled by linear interpolation in time (held at the ends): the EM's start."""
    X = X.copy()
    t = np.arange(len(X))
    for m in range(X.shape[1]):
        gone = miss[:, m]
        if gone.all():
            raise JaxfaceError(f"marker model: marker {m} is missing in every frame")
        if gone.any():
            for k in range(3):
                X[gone, m, k] = np.interp(t[gone], t[~gone], X[~gone, m, k])
    return X


def _rank(X: np.ndarray, obs: np.ndarray, energy: float) -> int:
    """The fewest components that keep ``energy`` of the variance, from the covariance of the
    samples present (each pair over the frames that have both): an interpolation of the gaps
    would add variance of its own and ask for components that then keep it."""
    W = obs.astype(np.float64)
    n = np.maximum(W.sum(0), 1.0)
    mean = np.where(obs, X, 0.0).sum(0) / n
    Xc = np.where(obs, X - mean, 0.0)
    C = (Xc.T @ Xc) / np.maximum(W.T @ W, 1.0)
    ev = np.linalg.eigvalsh((C + C.T) / 2)[::-1].clip(0)
    return int(np.searchsorted(np.cumsum(ev) / max(ev.sum(), 1e-300), energy) + 1)


def fit_model(takes, rank: int | None = None, energy: float = ENERGY,
              iterations: int | None = None, tol: float = 1e-4,
              ridge: float | None = RIDGE) -> MarkerModel:
    """Learn a :class:`MarkerModel` from one take or several of the same marker set (the takes
    should be stabilised: the model is of the face in the head frame). ``rank``: the number of
    components (default :data:`MAX_RANK`). ``ridge``: the noise variance as a fraction of a
    coordinate's mean variance, fitted by EM with the posterior covariance
    (:func:`jaxface.capture.ppca.em_ppca`); None: the labelling template's model, the fewest
    components that keep ``energy`` of the variance (at most :data:`TEMPLATE_RANK`), the noise
    what they leave over. ``iterations``: of the EM and of the imputation it starts from
    (default :data:`ITERATIONS` and :data:`START_ITERATIONS`; the template's
    :data:`TEMPLATE_ITERATIONS`)."""
    takes = [takes] if isinstance(takes, Take) else list(takes)
    if not takes:
        raise JaxfaceError("marker model: no take to learn from")
    names, units = takes[0].names, takes[0].units
    from ..units import scale_factor

    blocks = []
    for tk in takes:
        missing = [n for n in names if n not in tk.names]
        if missing:
            raise JaxfaceError(f"marker model: a take lacks marker(s) {', '.join(missing[:5])}")
        blocks.append(tk.select(names).markers.astype(np.float64)
                      * scale_factor(tk.units, units))
    X = np.concatenate(blocks)
    frames = len(X)
    if len(X) > FIT_FRAMES:  # a long take: frames spread over all of it teach the same model
        rows = np.unique(np.linspace(0, len(X) - 1, FIT_FRAMES).round().astype(int))
        seen = np.isfinite(X).all(2)
        few = seen[rows].sum(0) < RARE_ROWS  # and the frames of a marker seen for a moment
        if few.any():
            more = np.flatnonzero(seen[:, few].any(1))
            rows = np.union1d(rows, more[np.unique(np.linspace(
                0, len(more) - 1, min(len(more), FIT_FRAMES // 10)).round().astype(int))])
        X = X[rows]
    T, M, _ = X.shape
    miss = ~np.isfinite(X).all(2)
    seen = (~miss).sum(0)
    if (seen < 2).any():
        bad = [names[m] for m in np.nonzero(seen < 2)[0]]
        raise JaxfaceError(f"marker model: marker(s) {', '.join(bad[:5])} seen in fewer than "
                           "2 frames")
    Xf = _interpolated(X, miss).reshape(T, -1)
    obs = np.repeat(~miss, 3, axis=1)
    D = 3 * M
    Xo = X.reshape(T, -1)
    K = rank or _rank(X.reshape(T, -1), obs, energy)
    K = int(min(K, TEMPLATE_RANK, D - 1, max(T - 1, 1)))
    Xf = _imputed(Xo, obs, Xf, K,
                  iterations or (START_ITERATIONS if ridge else TEMPLATE_ITERATIONS), tol)
    if ridge:  # the fill's model: many components, the noise held at the ridge, proper EM
        K = int(min(rank or MAX_RANK, D - 1, max(T - 1, 1)))
        n2 = max(ridge * float(np.var(Xf, axis=0).sum()) / D, 1e-12)
        W, mean = em_ppca(Xo, obs, Xf, K, n2, iterations or ITERATIONS, tol)
        U, scale, _ = np.linalg.svd(W, full_matrices=False)
        return MarkerModel(tuple(names), mean, U, np.maximum(scale, 1e-9 * max(scale[0], 1e-300)),
                           float(np.sqrt(n2)), units, frames)
    mean = Xf.mean(0)
    Xc = Xf - mean
    ev, U = np.linalg.eigh(Xc.T @ Xc / T)
    ev, U = ev[::-1].clip(0), U[:, ::-1]
    noise = float(np.sqrt(max(ev[K:].mean() if K < D else 0.0, 1e-12)))
    scale = np.sqrt(np.maximum(ev[:K] - noise**2, noise**2))
    return MarkerModel(tuple(names), mean, U[:, :K].copy(), scale, noise, units, frames)


def model_fill(take: Take, model: MarkerModel, max_gap_s: float | None = None,
               min_gap_s: float = 0.0, locality_mm: float | None = LOCALITY_MM,
               decay_s: float | None = DECAY_S, only=None) -> tuple[Take, np.ndarray, np.ndarray]:
    """Fill the gaps of ``take`` (in the head frame, as the model) that last at least
    ``min_gap_s`` and at most ``max_gap_s`` seconds: the model's conditional mean given the
    frame's other markers, corrected over the gap so that it meets the marker's own samples at
    both ends (at one end for a gap at the take's start or end), the correction fading toward
    the model alone with the time constant ``decay_s`` inside long gaps. Returns the take,
    the filled mask (T, M) and the expected error of each filled sample (T, M; take units,
    NaN where nothing was filled). Markers the model lacks are left as they are, and so are
    those not in ``only`` (names; None: every marker)."""
    from ..units import scale_factor

    f = scale_factor(take.units, model.units)
    idx = [take.names.index(n) for n in model.names if n in take.names]
    if len(idx) < len(model.names):
        lacking = [n for n in model.names if n not in take.names]
        raise JaxfaceError(f"marker model: the take lacks marker(s) {', '.join(lacking[:5])} "
                           "of the model")
    A = take.markers.astype(np.float64)
    X = A[:, idx] * f
    T, M, _ = X.shape
    miss = ~np.isfinite(X).all(2)
    lo = max(1, int(np.ceil(min_gap_s * take.fps - 1e-9)))
    hi = np.inf if max_gap_s is None else max_gap_s * take.fps
    named = None if only is None else set(only)
    want = range(M) if named is None else [m for m in range(M) if model.names[m] in named]
    gaps = [(m, s, e) for m in want for s, e in runs(miss[:, m]) if lo <= e - s <= hi]
    filled = np.zeros((T, M), bool)
    err = np.full((T, M), np.nan)
    if not gaps:
        return take, np.zeros(A.shape[:2], bool), np.full(A.shape[:2], np.nan)
    ref = model.mean.reshape(M, 3)
    out = X.copy()
    by_marker: dict[int, list] = {}
    for m, s, e in gaps:
        by_marker.setdefault(m, []).append((s, e))
    for m, spans in by_marker.items():
        trust = None
        if locality_mm:
            d = np.linalg.norm(ref - ref[m], axis=1) * scale_factor(model.units, "mm")
            trust = np.repeat(np.maximum(np.exp(-0.5 * (d / locality_mm) ** 2), 1e-4), 3)
        # every gap of this marker with up to EDGE_FRAMES of its samples on either side, in one
        # batched conditional (the marker itself hidden at the edges too)
        pieces = []
        for s, e in spans:
            lo_t = s
            while lo_t > 0 and s - lo_t < EDGE_FRAMES and not miss[lo_t - 1, m]:
                lo_t -= 1
            hi_t = e
            while hi_t < T and hi_t - e < EDGE_FRAMES and not miss[hi_t, m]:
                hi_t += 1
            pieces.append(np.arange(lo_t, hi_t))
        rows = np.concatenate(pieces)
        pres = ~miss[rows]
        pres[:, m] = False
        P, V = marker_conditional(model, X[rows].reshape(len(rows), -1),
                                   np.repeat(pres, 3, axis=1), m, trust)
        at = 0
        for (s, e), r in zip(spans, pieces, strict=True):
            p, v = P[at:at + len(r)], V[at:at + len(r)]
            at += len(r)
            inside = (r >= s) & (r < e)
            before, after = r < s, r >= e
            a = (X[r[before], m] - p[before]).mean(0) if before.any() else None
            b = (X[r[after], m] - p[after]).mean(0) if after.any() else None
            if a is None and b is None:
                a = b = np.zeros(3)
            a = b if a is None else a
            b = a if b is None else b
            tt = np.arange(s, e)
            u = ((tt - (s - 1)) / (e - s + 1))[:, None]
            corr = (1 - u) * a + u * b
            if decay_s:  # far from both edges the offsets say less: fade toward the model
                k = decay_s * take.fps
                fade = np.maximum(np.exp(-(tt - s + 1) / k), np.exp(-(e - tt) / k))[:, None]
                corr = corr * fade
            out[s:e, m] = p[inside] + corr
            filled[s:e, m] = True
            err[s:e, m] = v[inside]
    A[:, idx] = np.where(filled[..., None], out / f, A[:, idx])
    full = np.zeros(A.shape[:2], bool)
    full[:, idx] = filled
    ferr = np.full(A.shape[:2], np.nan)
    ferr[:, idx] = err / f
    return Take(A.astype(np.float32), take.names, take.fps, take.units, dict(take.meta)), \
        full, ferr


def own_model(take: Take) -> MarkerModel | None:
    """The model of ``take`` itself, of the markers it sees in at least :data:`MIN_SEEN`
    frames (the others are left to the reconstruction), or None where fewer than 3 markers
    are seen that often."""
    seen = (~take.missing).sum(0) >= MIN_SEEN
    if seen.sum() < 3:
        return None
    names = [n for n, s in zip(take.names, seen, strict=True) if s]
    return fit_model(take if len(names) == take.n_markers else take.select(names))


def model_from_sources(sources, names) -> MarkerModel:
    """The model of ``sources``: a :class:`MarkerModel` (checked against ``names``), or takes
    of the same actor and marker set (a range-of-motion take, other takes of the day, each in
    its head frame) learned from together."""
    sources = list(sources) if isinstance(sources, list | tuple) else [sources]
    models = [s for s in sources if isinstance(s, MarkerModel)]
    if models:
        if len(sources) > 1:
            raise JaxfaceError("model_from: give one saved marker model, or takes to learn "
                               "one from, not both")
        lacking = [n for n in models[0].names if n not in names]
        if lacking:
            raise JaxfaceError(f"model_from: the take lacks marker(s) {', '.join(lacking[:5])} "
                               "of the saved model")
        return models[0]
    takes = []
    for tk in sources:
        if not isinstance(tk, Take):
            raise JaxfaceError(f"model_from: expected takes or a MarkerModel, got "
                               f"{type(tk).__name__}")
        takes.append(tk.select([n for n in names if n in tk.names], what="model"))
    common = [n for n in names if all(n in t.names for t in takes)]
    return fit_model([t.select(common) for t in takes])

"""A labelled take as a deformable template for the labeller (:mod:`jaxface.capture.label`):
the marker model's mean shape and basis in the take's head frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import JaxfaceError
from .take import Take


@dataclass(frozen=True)
class Template:
    """A labelled take's markers as a deformable template: the model's mean shape (M, 3) and
    basis, in the template's head frame and units."""

    names: tuple[str, ...]
    mean: np.ndarray  # (M, 3)
    basis: np.ndarray  # (3M, K)
    scale: np.ndarray  # (K,)
    units: str

    @property
    def n_markers(self) -> int:
        return len(self.names)


def build_template(take: Take, model=None) -> Template:
    """A :class:`Template` from a labelled take (its frames turned onto its rest shape, the
    marker model learned from them), or from a saved ``model``
    (:class:`~jaxface.capture.model.MarkerModel`)."""
    if model is None:
        from .model import fit_model

        if take.n_markers < 4:
            raise JaxfaceError(f"template: expected a labelled take of at least 4 markers, got "
                               f"{take.n_markers}")
        seen = ~take.missing.all(0)
        if not seen.all():
            gone = [n for n, s in zip(take.names, seen, strict=True) if not s]
            raise JaxfaceError(f"template: marker(s) {', '.join(gone[:5])} are never seen in the "
                               "labelled take; a template needs every marker in some frame")
        model = fit_model(_head_frame(take), ridge=None)
    M = len(model.names)
    return Template(tuple(model.names), model.mean.reshape(M, 3), model.basis,
                    np.asarray(model.scale, np.float64), model.units)


def _head_frame(take: Take) -> Take:
    """Every frame turned onto the take's rest shape (each marker's median) by a rigid fit of
    the third of the markers that move least (chosen after a first fit of all): the head
    motion out, the expression in, which is all a template needs (and much cheaper than
    :func:`jaxface.capture.stabilize.stabilize`)."""
    from .rigid import kabsch_batch

    X = take.markers.astype(np.float64)
    seen = ~np.isnan(X[..., 0])
    rest = np.nanmedian(X, axis=0)
    w = seen.astype(np.float64)
    for _ in range(2):
        R, t = kabsch_batch(np.where(seen[..., None], X, 0.0),
                            np.broadcast_to(rest, X.shape), w)
        Y = np.einsum("tij,tmj->tmi", R, X) + t[:, None]
        spread = np.nanmedian(np.linalg.norm(Y - rest, axis=2), axis=0)  # (M,)
        w = seen * (spread <= np.percentile(spread, 30))[None]  # the stillest third
    return Take(Y.astype(np.float32), take.names, take.fps, take.units)


#: shapes drawn from a template's model when it is refitted (:func:`refit_template`)
REFIT_SAMPLES = 2000


def refit_template(tpl: Template, labelled: Take, samples: int = REFIT_SAMPLES, seed: int = 0,
                   noise_mm: float = 0.3) -> Template:
    """The template learned again from ``samples`` shapes drawn from ``tpl``'s model (its
    mean, basis and spread, with ``noise_mm`` of noise) together with the frames of
    ``labelled`` (a first labelling with the template's names, gaps and all, in any pose):
    expressions the template lacks and those frames show become part of its shape space."""
    from ..units import scale_factor

    rng = np.random.default_rng(seed)
    M, K = tpl.n_markers, tpl.basis.shape[1]
    z = rng.normal(size=(samples, K)) * tpl.scale
    S = tpl.mean[None] + (z @ tpl.basis.T).reshape(samples, M, 3)
    S += rng.normal(scale=noise_mm * scale_factor("mm", tpl.units), size=S.shape)
    own = labelled.select(tpl.names)
    X = own.markers.astype(np.float64) * scale_factor(own.units, tpl.units)
    both = Take(np.concatenate([S, X]).astype(np.float32), tpl.names, labelled.fps, tpl.units)
    return build_template(both)

"""The capture stage: a take (T frames × M markers × 3, gaps as NaN) and its clean-up in a
fixed order (trim, spikes, head stabilisation, gap fill, low-pass, neutral frame).

Submodules: ``take`` (:class:`Take`), ``preprocess``, ``stabilize``, ``gaps``, ``rigid``
(Kabsch fits shared by the stabiliser and the fills).
"""

from .._lazy import attach

__getattr__, __dir__, __all__ = attach(
    __name__, ["take", "preprocess", "stabilize", "gaps", "rigid"], {"Take": "take"})

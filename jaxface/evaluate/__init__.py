"""Evaluation: error metrics (``metrics``) and a result against its dense truth (``truth``,
``jaxface evaluate``). The names of 0.3's ``jaxface.evaluate`` module are re-exported here."""

from .._lazy import attach

__getattr__, __dir__, __all__ = attach(
    __name__, ["metrics", "truth"],
    dict.fromkeys(["auto_regions", "evaluate", "evaluate_arrays", "format_summary",
                   "load_region_masks"], "truth"))

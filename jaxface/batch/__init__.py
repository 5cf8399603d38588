"""Capture-day batches (``jaxface batch``): manifests, one operator for many takes, resumable
outputs with checksums, per-take reports and an index. The names of 0.3's ``jaxface.batch``
module are re-exported here."""

from .._lazy import attach

__getattr__, __dir__, __all__ = attach(
    __name__, ["manifest", "runner"],
    {**dict.fromkeys(["KNOWN", "TAKE_KEYS", "Job", "Manifest", "load_manifest"], "manifest"),
     **dict.fromkeys(["input_checksum", "sidecar", "record_output", "is_done", "process_take",
                      "run_batch", "format_summary"], "runner")})

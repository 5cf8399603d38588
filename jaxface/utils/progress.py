"""Progress bars: on a terminal only, unless asked for.

``progress`` everywhere in jaxface: ``None`` or ``False`` draws none; ``"auto"`` (what the CLI
passes) draws one only when stderr is a terminal, so a log file (``2> log.txt``) gets no
carriage-return lines; ``True`` or ``"always"`` draws one wherever stderr goes (a notebook, or
``--progress`` on the command line)."""

from __future__ import annotations

PROGRESS = (None, False, True, "auto", "always", "never")


def progress_bar(progress, total: int, desc: str, unit: str = "frame", leave: bool = False):
    """A tqdm bar of ``total`` steps, or None where ``progress`` asks for none."""
    if progress not in PROGRESS:
        raise ValueError(f"progress: expected None, False, True, 'auto', 'always' or 'never', "
                         f"got {progress!r}")
    if not progress or progress == "never":
        return None
    from tqdm import tqdm

    # tqdm's disable=None: drawn only when its file (stderr) is a terminal
    return tqdm(total=total, unit=unit, desc=desc, leave=leave,
                disable=None if progress == "auto" else False)


def cli_progress(a) -> str:
    """What ``--progress`` / ``--no-progress`` ask for: ``always``, ``never`` or ``auto``."""
    if getattr(a, "no_progress", False):
        return "never"
    return "always" if getattr(a, "progress", False) else "auto"

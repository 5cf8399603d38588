"""Error types. Every message names the argument, what was expected and what came."""


class JaxfaceError(ValueError):
    """Base class of every error jaxface raises on bad input (a ``ValueError``)."""


class FileFormatError(JaxfaceError):
    """A file could not be read: truncated, corrupt or of an unexpected layout."""


class SingularSystemError(JaxfaceError):
    """An RBF system cannot be solved; the message says why (duplicates, coplanarity, ...)."""


class RigError(JaxfaceError):
    """A rig does not fit the mesh or the take."""


class MissingInfoError(FileFormatError):
    """A file lacks something the caller can supply: ``what`` is the keyword (``fps``,
    ``units``); the CLI names its flag (``--fps``, ``--units``) instead."""

    def __init__(self, message: str, what: str):
        super().__init__(message)
        self.what = what

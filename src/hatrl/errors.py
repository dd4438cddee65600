"""User-facing errors. The CLI prints these as one line and exits non-zero, without a traceback."""

from __future__ import annotations

import errno
import os


class HatrlError(Exception):
    """A mistake the user can fix: the message says how."""


class ConfigError(HatrlError, ValueError):
    """An invalid hyperparameter or option."""


class UsageError(ConfigError):
    """A command line argparse cannot parse (unknown option, a value of the wrong type, malformed JSON)."""


class RunDirError(HatrlError):
    """A run directory that cannot be created, resumed or read as asked."""


class CheckpointError(HatrlError):
    """A checkpoint that is missing, truncated or corrupt."""


class NonFiniteError(HatrlError):
    """A loss, parameter or observation became NaN/inf during training."""


class StorageError(HatrlError):
    """The file system refused a write: full, read-only, no permission (the message names the path)."""


_REASONS = {errno.ENOSPC: "no space left on device", errno.EDQUOT: "disk quota exceeded",
            errno.EROFS: "read-only file system", errno.EACCES: "permission denied", errno.EPERM: "permission denied"}


def os_error_message(e: OSError, doing: str = "writing", path: str | os.PathLike | None = None) -> str:
    """One line for a failed file operation: ``"no space left on device writing /runs/a/checkpoint.pt"``."""
    reason = _REASONS.get(e.errno) or (e.strerror or type(e).__name__).lower()
    where = path if path is not None else e.filename
    return f"{reason} {doing} {where}" if where is not None else f"{reason} ({e})"

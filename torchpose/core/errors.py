"""Errors that the command line reports as one line (no traceback) with a non-zero exit."""

from __future__ import annotations


class TorchposeError(Exception):
    """Base class of the errors a user can act on: bad input, bad config, nothing found."""

    exit_code = 2


class InputError(TorchposeError):
    """The input video / frames folder / annotation file is missing, empty or unreadable."""


class ConfigError(TorchposeError):
    """A configuration value is out of its allowed range."""


class NotFoundError(TorchposeError):
    """The method found nothing to report (e.g. no stylised pose in the video)."""

    exit_code = 3

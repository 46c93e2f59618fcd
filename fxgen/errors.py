"""Exceptions raised by fxgen and render.

Library code raises; the command line turns :class:`InputError` into a message and exit code 2.
"""


class FxgenError(Exception):
    """Base class of every error fxgen raises on purpose."""


class InputError(FxgenError, ValueError):
    """Bad input from a user: a file, a key, a value. The message names it and what was expected."""


class MissingLandmarkError(InputError, KeyError):
    """A feature needs a landmark the face does not have."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class Interrupted(FxgenError):
    """The user stopped a run (Ctrl-C); the message says how far it got. Nothing half-written
    is left behind, and what is complete stays."""

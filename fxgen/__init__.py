"""fxgen: geometry for faces with expression wrinkles and tears (Lin & Cheng).

Millimetres everywhere; +y up, the face looks along +z. This package never imports mitsuba.
"""

from fxgen._version import __version__
from fxgen.errors import FxgenError, InputError, MissingLandmarkError

__all__ = ["__version__", "FxgenError", "InputError", "MissingLandmarkError"]

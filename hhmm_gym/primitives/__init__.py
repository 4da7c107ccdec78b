"""The primitive library: recognise, learn and generate motion primitives (the paper's second stage).

* :class:`PrimitiveLibrary`: ``observe(segment) -> Recognition``, ``generate(pid)``.
* :class:`LibraryConfig`: its settings.
"""

from .config import LibraryConfig
from .library import PrimitiveLibrary, Recognition

__all__ = ["LibraryConfig", "PrimitiveLibrary", "Recognition"]

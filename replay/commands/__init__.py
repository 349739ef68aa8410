"""The sub-commands of the ``flexbearing`` command line (:mod:`flexbearing.replay.cli`): each module parses its
arguments, calls the library and prints; heavy imports happen inside the handlers, so ``--help`` stays fast.

Internal to :mod:`flexbearing.replay`; the top of the dependency order (uses every other sub-package).
"""

__all__: list[str] = []

"""The exceptions of branchfilter: one base, and subclasses of the built-in errors they refine.

Every error the package raises for bad input, bad parameters or a bad model file derives from
:class:`BranchfilterError`, so ``except branchfilter.BranchfilterError`` catches them all; each
also derives from ``ValueError`` or ``TypeError``, so ``except ValueError`` keeps working.
"""

from __future__ import annotations

__all__ = ["BranchfilterError", "BranchfilterTypeError", "BranchfilterValueError", "ModelError"]


class BranchfilterError(Exception):
    """Base of every error branchfilter raises on purpose."""


class BranchfilterValueError(BranchfilterError, ValueError):
    """A value out of its range or choices: an array's shape or content, a parameter."""


class BranchfilterTypeError(BranchfilterError, TypeError):
    """An argument of the wrong type or dtype, or an unknown keyword."""


class ModelError(BranchfilterValueError):
    """A model file that is not a segmentation model in the branchfilter ONNX format."""

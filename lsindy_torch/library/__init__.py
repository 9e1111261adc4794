"""Candidate libraries: Lagrangian terms φ_k(q, q̇), Rayleigh terms ψ_j(q̇), and hygiene."""
from .base import ExpressionLibrary, Library, sympy_to_torch
from .lagrangian import ConcatLibrary, PolynomialTrigLibrary, library_from_spec
from .rayleigh import RayleighLibrary

__all__ = ["Library", "ExpressionLibrary", "PolynomialTrigLibrary", "ConcatLibrary",
           "RayleighLibrary", "library_from_spec", "sympy_to_torch"]

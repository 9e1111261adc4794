"""Thin Hydra entry points (the only modules that import Hydra)."""

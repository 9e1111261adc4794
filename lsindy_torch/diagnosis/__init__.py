"""Residual diagnosis: find what the declared model misses, add it, report before and after.

    from lsindy_torch.diagnosis import diagnose, DiagnoseConfig, Libraries
"""
from .catalogue import EFFECT_NAMES, Effect, default_catalogue, user_effect
from .evaluate import Evaluation, evaluate_model, residual_series
from .loop import DiagnoseConfig, Diagnosis, Libraries, add_input_delays, diagnose

__all__ = ["EFFECT_NAMES", "Effect", "default_catalogue", "user_effect", "Evaluation",
           "evaluate_model", "residual_series", "DiagnoseConfig", "Diagnosis", "Libraries",
           "add_input_delays", "diagnose"]

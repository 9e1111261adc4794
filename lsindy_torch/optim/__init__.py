"""Proximal-gradient optimizers for L1-penalised problems (paper Section 2.4).

Minimise F(x) = f(x) + Σ_groups Σ_i w_i |x_i| over ``nn.Parameter``s, f evaluated by a
torch-style closure. Solvers (``torch.optim.Optimizer`` subclasses, one iteration per
``step(closure)``): :class:`PGD`, :class:`PGDLineSearch`, :class:`FISTA`, :class:`APGD`
(the default). :func:`minimize` runs one to convergence; :func:`lipschitz_constant`
gives L = λ_max(G) so that ``lr = 1 / L``.
"""
from .apgd import APGD
from .base import ProximalOptimizer
from .fista import FISTA
from .linesearch import PGDLineSearch
from .pgd import PGD
from .prox import l1_norm, soft_threshold
from .solve import SolveInfo, lipschitz_constant, minimize

OPTIMIZERS = {"pgd": PGD, "pgd_ls": PGDLineSearch, "fista": FISTA, "apgd": APGD}

__all__ = [
    "ProximalOptimizer",
    "PGD",
    "PGDLineSearch",
    "FISTA",
    "APGD",
    "OPTIMIZERS",
    "soft_threshold",
    "l1_norm",
    "SolveInfo",
    "minimize",
    "lipschitz_constant",
]

"""Ask/tell optimisers over ProMP weight vectors."""

from dereps.search.base import Optimizer, validate_batch
from dereps.search.cmaes import CMAES, CMAESConfig
from dereps.search.gauss_newton import GaussNewton, GaussNewtonConfig
from dereps.search.gaussian import Gaussian
from dereps.search.mechanisms import BufferConfig, ExpandedSearch, ExperienceBuffer, revisit_accepts
from dereps.search.prompt import PROMPT, PROMPTConfig
from dereps.search.reps import REPS, REPSConfig, UpdateDiagnostics, dual, solve_dual

__all__ = [
    "Optimizer",
    "validate_batch",
    "CMAES",
    "CMAESConfig",
    "PROMPT",
    "PROMPTConfig",
    "GaussNewton",
    "GaussNewtonConfig",
    "Gaussian",
    "REPS",
    "REPSConfig",
    "UpdateDiagnostics",
    "ExpandedSearch",
    "BufferConfig",
    "ExperienceBuffer",
    "revisit_accepts",
    "solve_dual",
    "dual",
]

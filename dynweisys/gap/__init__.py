"""Sim-to-real gap diagnosis: where the weighing residual sits, which effect, how far a fix goes.

Modules
-------
``residuals``
    :class:`ResidualTable` (the estimator's per-sample outputs with the known payload) and the
    stage residuals.
``signatures``
    Regressor columns of every effect of the registry and the generic :class:`Correction`.
``diagnose``
    Block cross-validated ranking, greedy selection, indistinguishability, shrink table.
``report``
    Markdown + PNG report; :func:`diagnose_main` for the CLI.
``harness``
    Withheld-effect evaluation (the only module that may run the plant, inside functions).

The diagnosis never imports :mod:`dynweisys.sim` and reads no truth beyond the known payload.
"""

from .diagnose import Diagnosis, diagnose, reference_fit
from .residuals import ResidualTable, stage_residuals
from .signatures import CORRECTIONS, SIGNATURES, Correction, CorrectionTerm, Signature, register_all

# The effects registry keeps, per effect, the plant switch, the estimator correction and the
# diagnosis signature together (DESIGN §7); the last two live here and join the registry when the
# diagnosis is loaded (an in-process registration, nothing is read or written).
register_all()

__all__ = [
    "ResidualTable",
    "stage_residuals",
    "Signature",
    "SIGNATURES",
    "CORRECTIONS",
    "Correction",
    "CorrectionTerm",
    "Diagnosis",
    "diagnose",
    "reference_fit",
]

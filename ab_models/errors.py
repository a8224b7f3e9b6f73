"""Error classes of ab_models.

* :class:`ABInputError` (a ``ValueError``): bad user input; the message names the problem
  and what to change.
* :class:`NumericalError` (a ``RuntimeError``): NaN, blow-up or non-convergence during a
  computation; the message says what to change.
"""


class ABInputError(ValueError):
    """Bad input to ab_models (shapes, signs, empty domains, NaN positions, ...)."""


class NumericalError(RuntimeError):
    """Numerical trouble in ab_models (NaN forces, blow-up, ...)."""

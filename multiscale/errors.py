"""Errors the `multiscale` commands report as one line and a non-zero exit, and the one
function that reports them."""
from __future__ import annotations

import sys
from typing import Callable

from ab_models.errors import ABInputError, NumericalError
from coupling.errors import CouplingError
from fe_models.errors import ConvergenceError, FEInputError

EXIT_INPUT = 2
EXIT_NUMERICAL = 3


class SceneError(ValueError):
    """A scene file or override is invalid (unknown key, wrong type, value out of range)."""


class OutputError(ValueError):
    """The output folder cannot be used as asked (holds an earlier run, not writable)."""


#: errors reported as one line and exit status EXIT_INPUT: the user's input cannot be used
INPUT_ERRORS = (SceneError, OutputError, FEInputError, ABInputError, CouplingError)
#: errors reported with exit status EXIT_NUMERICAL: the computation failed
NUMERICAL_ERRORS = (ConvergenceError, NumericalError)


def reporting_errors(prog: str, action: Callable[[], int]) -> int:
    """Run ``action``; an input error becomes one line ``PROG: error: ...`` on stderr and
    EXIT_INPUT, a numerical failure ``PROG: numerical error: ...`` and EXIT_NUMERICAL."""
    try:
        return action()
    except INPUT_ERRORS as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except NUMERICAL_ERRORS as exc:
        print(f"{prog}: numerical error: {exc}", file=sys.stderr)
        return EXIT_NUMERICAL

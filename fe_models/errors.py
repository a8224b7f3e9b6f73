"""Exceptions of the FE model. Both carry a one-line message meant for the user."""


class FEInputError(ValueError):
    """A scene value, mesh file or data file the FE model cannot use."""


class ConvergenceError(RuntimeError):
    """Newton failed even after the allowed number of load-step cutbacks."""

    def __init__(self, message, load_factor=None, pressure_mpa=None):
        super().__init__(message)
        self.load_factor = load_factor
        self.pressure_mpa = pressure_mpa

"""Error classes of the coupling package."""


class CouplingError(ValueError):
    """Bad input to the coupling: malformed mesh or points, agents outside the FE mesh,
    a corrupt FE history file. The message names the problem and what to change."""

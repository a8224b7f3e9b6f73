"""Errors the `multiscale` command reports as one line and a non-zero exit."""


class SceneError(ValueError):
    """A scene file or override is invalid (unknown key, wrong type, value out of range)."""


class OutputError(ValueError):
    """The output folder cannot be used as asked (holds an earlier run, not writable)."""

"""Exceptions that scripts catch to print one line instead of a traceback (no heavy imports)."""


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete or does not match the run."""

"""Errors that the command line turns into exit statuses: SceneError -> 2, RunError -> a failed case."""


class SceneError(ValueError):
    """Bad user input. `field` names the scene field (dotted path) at fault."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


class StabilityError(SceneError):
    """An explicit time step above an effect's stable limit."""


class RunError(RuntimeError):
    """A run stopped by a guard (NaN, impossible temperature, lost atoms) or by the engine."""


class Interrupted(RunError):
    """A run asked to stop by a signal (SIGUSR1, SIGTERM): its case folder is written (failed with a
    checkpoint to continue from, or finished), and the caller should stop too. Also SIGTERM while
    a bed is made (`folder` None): nothing of the bed is kept in the cache."""

    def __init__(self, message: str, folder=None):
        super().__init__(message)
        self.folder = folder  # the case folder, when known

    def __reduce__(self):  # keeps the folder across processes (a sweep's workers)
        return type(self), (str(self), self.folder)

"""The project's error for a setting, argument or config file that does not fit: it names the *field* (the
Python name of the setting, ``min_score``), never a command-line flag; ``hccepose.cli`` alone renders the field
as its flag (``--min-score``)."""

from __future__ import annotations

from collections.abc import Callable


class HccePoseError(Exception):
    """The base of the project's own errors: bad input or a run that cannot go on, each with a message a user
    can act on. The CLI prints these (and ValueError / OSError) as one line; anything else keeps its
    traceback, as the bug it is."""


class RunError(HccePoseError, RuntimeError):
    """A run that cannot go on: training diverged or stopped, a needed optional part (extra, GPU) is missing."""


class IncompleteSplitError(RunError):
    """A dataset split that a hccepose command started writing and did not finish (its completion record is
    missing). ``command`` (``synth``) and ``settings`` (``{field: value}``, the ones that differ from the
    defaults) describe the run that completes it; the CLI renders them as a command line."""

    def __init__(self, message: str, *, command: str, settings: dict) -> None:
        self.message = message
        self.command = command
        self.settings = dict(settings)
        super().__init__(message)

    def __reduce__(self) -> tuple:
        """Pickles with its command and settings (errors cross process pools)."""
        return _rebuild_incomplete, (self.message, self.command, self.settings)


def _rebuild_incomplete(message: str, command: str, settings: dict) -> IncompleteSplitError:
    return IncompleteSplitError(message, command=command, settings=settings)


class ConfigError(HccePoseError, ValueError):
    """A setting that does not fit. ``field``: the setting's name (``min_score``, or a dotted path
    ``optim.batch_size``); ``source``: the file or mapping it came from. ``str()`` reads
    ``"SOURCE: FIELD: MESSAGE"`` (the parts that are set); :meth:`render` names the field another way."""

    def __init__(self, message: str, *, field: str | None = None, source: str | None = None) -> None:
        self.message = message
        self.field = field
        self.source = source
        super().__init__(self.render())

    def render(self, name: Callable[[str], str] = str) -> str:
        """The message with the field named by ``name(field)`` (the CLI passes its flag renderer)."""
        parts = [p for p in (self.source, name(self.field) if self.field else None) if p]
        return ": ".join([*parts, self.message])

    def __reduce__(self) -> tuple:
        """Pickles with its field and source (errors cross process pools)."""
        return _rebuild, (type(self), self.message, self.field, self.source)


class MissingPathError(ConfigError, FileNotFoundError):
    """A setting that names a file or folder that does not exist (also a FileNotFoundError)."""


def _rebuild(cls: type[ConfigError], message: str, field: str | None, source: str | None) -> ConfigError:
    return cls(message, field=field, source=source)

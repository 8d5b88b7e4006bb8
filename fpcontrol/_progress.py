"""What a long computation says while it runs: a stage log and progress of long stages.

The library reports on the ``"fpcontrol"`` logger: every pipeline stage logs its name and
wall time when it ends (``linearize 0.4 s``) at INFO, its start at DEBUG, and a long stage
(the manoeuvre, a Monte Carlo) reports the fraction done. Used as a library nothing is
printed unless the caller configures :mod:`logging` (the logger has a ``NullHandler``);
the command line calls :func:`configure`, which prints

- on a terminal: ``fpcontrol: linearize 0.4 s`` lines and tqdm bars for long stages;
- otherwise (``make``, CI logs): timestamped lines, ``2026-12-16T18:30:01Z fpcontrol:
  manoeuvre 40 %`` at tenths of a long stage (at most one line per 5 s), so a log shows
  progress without bars.

``-q/--quiet`` keeps warnings only (no stage lines, no bars); ``-v/--verbose`` adds the
start of each stage and details.
"""

from __future__ import annotations

import logging
import sys
import time
from contextlib import contextmanager

__all__ = ["LOGGER", "stage", "Steps", "configure", "bars_allowed", "logged", "QUIET", "NORMAL", "VERBOSE"]

LOGGER = logging.getLogger("fpcontrol")
LOGGER.addHandler(logging.NullHandler())

QUIET, NORMAL, VERBOSE = -1, 0, 1
#: Shortest time between two progress lines of one stage without a terminal, s.
LINE_INTERVAL_S = 5.0
_state = {"verbosity": None, "stream": None}


class _UTCFormatter(logging.Formatter):
    converter = time.gmtime


class _Handler(logging.StreamHandler):
    """Writes to the given stream, or to whatever ``sys.stderr`` is when a line is written
    (so a replaced stderr - a test's capture, a notebook - gets the lines)."""

    def __init__(self, stream=None):
        self._fixed = stream
        super().__init__(stream)

    @property
    def stream(self):
        return self._fixed if self._fixed is not None else sys.stderr

    @stream.setter
    def stream(self, value):
        self._fixed = value if value is not sys.stderr else None


def configure(verbosity: int = NORMAL, stream=None) -> None:
    """Print the stage log on ``stream`` (the command line does this once per command).

    Parameters
    ----------
    verbosity : int
        :data:`QUIET` (warnings only, no bars), :data:`NORMAL` (stage lines, bars on a
        terminal) or :data:`VERBOSE` (also stage starts and details).
    stream : file, optional
        Default ``sys.stderr``.
    """
    for h in [h for h in LOGGER.handlers if isinstance(h, _Handler)]:
        LOGGER.removeHandler(h)
    handler = _Handler(stream)
    if _isatty(handler.stream):
        handler.setFormatter(logging.Formatter("fpcontrol: %(message)s"))
    else:
        handler.setFormatter(_UTCFormatter("%(asctime)s fpcontrol: %(message)s",
                                           datefmt="%Y-%m-%dT%H:%M:%SZ"))
    LOGGER.addHandler(handler)
    LOGGER.setLevel({QUIET: logging.WARNING, NORMAL: logging.INFO}.get(verbosity, logging.DEBUG))
    LOGGER.propagate = False
    _state["verbosity"], _state["stream"] = verbosity, handler


def logged() -> bool:
    """Whether the command line prints the stage log (:func:`configure` was called)."""
    return _state["verbosity"] is not None and _state["verbosity"] > QUIET


def bars_allowed() -> bool | None:
    """Whether a progress bar may be drawn: False when quiet, None (decide by the terminal)
    otherwise."""
    return False if _state["verbosity"] == QUIET else None


def _isatty(stream) -> bool:
    return bool(getattr(stream, "isatty", lambda: False)())


@contextmanager
def stage(name: str):
    """Log ``name`` and its wall time when the block ends (``name failed after 1.2 s`` when
    it raises).

    Parameters
    ----------
    name : str
        What the stage does, as a reader says it (``"nominal run"``).

    Yields
    ------
    None
    """
    LOGGER.debug("%s …", name)
    t0 = time.perf_counter()
    try:
        yield
    except BaseException:
        LOGGER.info("%s stopped after %.1f s", name, time.perf_counter() - t0)
        raise
    LOGGER.info("%s %.1f s", name, time.perf_counter() - t0)


class Steps:
    """Progress of one long stage, fed with the fraction done.

    A tqdm bar when the command line prints on a terminal, a log line at every tenth
    otherwise; nothing when the stage log is not shown.

    Parameters
    ----------
    name : str
        The stage (``"manoeuvre"``).
    """

    def __init__(self, name: str):
        self.name = name
        self.bar = None
        self.decile = 0
        self.last = time.perf_counter()
        handler = _state["stream"]
        stream = None if handler is None else handler.stream
        if (_state["verbosity"] is not None and _state["verbosity"] > QUIET and stream is not None
                and _isatty(stream)):
            from tqdm import tqdm

            self.bar = tqdm(total=100, desc=name, unit="%", file=stream, leave=False,
                            bar_format="{desc} {percentage:3.0f}% |{bar}| {elapsed}<{remaining}")

    def __call__(self, fraction: float) -> None:
        """The stage is ``fraction`` (0 to 1) done."""
        pct = 100.0 * min(max(float(fraction), 0.0), 1.0)
        if self.bar is not None:
            self.bar.n = pct
            self.bar.refresh()
            return
        decile = int(pct // 10)
        now = time.perf_counter()
        if decile > self.decile and decile < 10 and now - self.last >= LINE_INTERVAL_S:
            self.decile, self.last = decile, now
            LOGGER.info("%s %d %%", self.name, 10 * decile)

    def close(self) -> None:
        """Remove the bar (the stage's own line follows)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None

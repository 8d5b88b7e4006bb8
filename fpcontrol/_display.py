"""How results look in a terminal and a notebook: one short line, or one compact table.

A class decorated with :func:`displayed` defines ``_display(self) -> Display``: its kind,
a few key facts for the one-line ``repr`` and the rows of its ``_repr_html_`` table.
``repr`` never prints an array: a ``ControllerSet`` or an ``Envelope`` reads in one line
(what, sizes, key numbers) however large the data it holds. Numbers go through the one
formatter (:mod:`fpcontrol._format`); every cell of the HTML table is escaped.
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field

from ._format import fmt

__all__ = ["Display", "displayed", "MAX_REPR_CHARS"]

#: Longest one-line repr; facts beyond it are cut with an ellipsis.
MAX_REPR_CHARS = 160


@dataclass(frozen=True)
class Display:
    """What an object shows of itself.

    Parameters
    ----------
    kind : str
        The class as a reader names it (``"LinearPlant"``).
    brief : list of str
        Key facts for the one-line repr, most telling first.
    rows : list of (str, object)
        Label and value of each row of the HTML table (values through the formatter).
    """

    kind: str
    brief: list = field(default_factory=list)
    rows: list = field(default_factory=list)


def _cell(value) -> str:
    if isinstance(value, float | int) and not isinstance(value, bool):
        return fmt(value, 4, typographic=True)
    return str(value)


def _repr(self) -> str:
    d = self._display()
    text = f"<{d.kind}: {', '.join(str(b) for b in d.brief)}>" if d.brief else f"<{d.kind}>"
    text = " ".join(text.split())  # one line whatever a name holds
    if len(text) > MAX_REPR_CHARS:
        text = text[: MAX_REPR_CHARS - 2] + "…>"
    return text


def _repr_html(self) -> str:
    d = self._display()
    body = "".join(
        f"<tr><th style='text-align:left;padding-right:1em'>{html.escape(str(label))}</th>"
        f"<td style='text-align:left'>{html.escape(_cell(value))}</td></tr>"
        for label, value in d.rows)
    return (f"<table class='fpcontrol'><caption style='text-align:left;font-weight:bold'>"
            f"{html.escape(d.kind)}</caption>{body}</table>")


def displayed(cls):
    """Give a class with a ``_display`` method its ``__repr__`` and ``_repr_html_``.

    Apply it above ``@dataclass`` so it replaces the generated field-by-field repr.

    Parameters
    ----------
    cls : type
        A class defining ``_display(self) -> Display``.

    Returns
    -------
    type
        The same class.
    """
    cls.__repr__ = _repr
    cls._repr_html_ = _repr_html
    return cls

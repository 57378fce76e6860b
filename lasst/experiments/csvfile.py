"""The one CSV writer of the project: the library's ``table2.csv`` and ``runs.csv`` and every CSV
the service answers (Table 2, the runs, the study's results, choices and participants).

A text cell that a spreadsheet would run as a formula is written so it is shown as text and never
evaluated. A spreadsheet may split a line on ``,`` (the file's separator) or on ``;`` (the list
separator of many locales), so a text cell is guarded as a whole and piece by piece:

* every ``;``-separated piece of it that starts (after blanks) with ``=``, ``+``, ``-``, ``@``, a
  tab or a carriage return gets a leading apostrophe (the whole cell is the first piece);
* a cell holding ``;``, ``,``, a quote or a line break is written between double quotes.

Only text is guarded: numbers (``int``, ``float``) stay numbers, so a negative score is written
``-0.25`` and still reads back as a number; a number that arrives as text (``"-5"`` typed as a
prompt) is text and is guarded.

Cells: ``None`` is empty, a float is written exactly (``repr``: the shortest text that reads back
to the same float), a bool as ``True``/``False``, a list or tuple as its items joined with ``;``
(then guarded, being text).
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")
#: A cell holding any of these is quoted (``;``: a spreadsheet's other list separator).
QUOTED_WHEN_HOLDING = (",", ";", '"', "\n", "\r")


def _guarded_piece(piece: str) -> str:
    blanks = len(piece) - len(piece.lstrip(" "))
    rest = piece[blanks:]
    return piece[:blanks] + "'" + rest if rest.startswith(FORMULA_STARTS) else piece


def csv_cell(value: Any) -> str:
    """One cell's text, unquoted (see the module's docstring)."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    text = ";".join(str(v) for v in value) if isinstance(value, (list, tuple)) else str(value)
    if text.startswith(FORMULA_STARTS):
        text = "'" + text
    return ";".join(_guarded_piece(piece) if i else piece
                    for i, piece in enumerate(text.split(";")))


def _field(text: str) -> str:
    if any(c in text for c in QUOTED_WHEN_HOLDING):
        return '"' + text.replace('"', '""') + '"'
    return text


def _line(cells: Sequence[Any]) -> str:
    return ",".join(_field(csv_cell(v)) for v in cells) + "\n"


def csv_lines(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """CSV text: the header, then one line per row of cells."""
    return _line(header) + "".join(_line(row) for row in rows)


def csv_text(rows: Iterable[Mapping[str, Any]], fields: Sequence[str]) -> str:
    """CSV text of dict rows: the header ``fields``, then each row's values of those fields."""
    return csv_lines(fields, ([row.get(f) for f in fields] for row in rows))

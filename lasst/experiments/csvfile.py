"""The one CSV writer of the project: the library's ``table2.csv`` and ``runs.csv`` and every CSV
the service answers (Table 2, the runs, the study's results, choices and participants).

A text cell that a spreadsheet would run as a formula (it starts with ``=``, ``+``, ``-``, ``@``,
a tab or a carriage return) is written with a leading apostrophe, so a hostile prompt or name is
shown as text and never evaluated. Only text is guarded: numbers (``int``, ``float``) stay numbers,
so a negative score is written ``-0.25`` and still reads back as a number; a number that arrives
as text (``"-5"`` typed as a prompt) is text and is guarded.

Cells: ``None`` is empty, a float is written exactly (``repr``: the shortest text that reads back
to the same float), a bool as ``True``/``False``, a list or tuple as its items joined with ``;``
(then guarded, being text).
"""
from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def csv_cell(value: Any) -> str:
    """One cell's text (see the module's docstring)."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    text = ";".join(str(v) for v in value) if isinstance(value, (list, tuple)) else str(value)
    return "'" + text if text.startswith(FORMULA_STARTS) else text


def csv_lines(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """CSV text: the header, then one line per row of cells."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([csv_cell(h) for h in header])
    for row in rows:
        w.writerow([csv_cell(v) for v in row])
    return buf.getvalue()


def csv_text(rows: Iterable[Mapping[str, Any]], fields: Sequence[str]) -> str:
    """CSV text of dict rows: the header ``fields``, then each row's values of those fields."""
    return csv_lines(fields, ([row.get(f) for f in fields] for row in rows))

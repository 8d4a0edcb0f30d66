"""The rows of a CSV text, with the csv module's own errors (a field over its size limit, a
NUL byte, an unclosed quote) turned into one line naming the file and the line."""

from __future__ import annotations

import csv


def csv_rows(lines, what: str) -> list[list[str]]:
    """Every row of `lines` (a text's lines, or a file object); `what` names the file."""
    reader = csv.reader(lines)
    rows = []
    try:
        for row in reader:
            rows.append(row)
    except csv.Error as e:
        raise ValueError(f"{what} line {reader.line_num}: not CSV ({e}); save it again as comma-separated text") from None
    return rows

"""A fixed-width text table for the scripts' printed results: one row per record, "—" where a
figure does not apply (None, or not finite)."""

from __future__ import annotations

import math

from shields.report import SAFETY_STATUSES

NA = "—"


def cell(value, spec: str = "") -> str:
    """``value`` formatted by ``spec``; :data:`NA` for None and non-finite numbers."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return NA
    return format(value, spec)


def table(columns: list[tuple[str, str, str]], rows: list[dict]) -> str:
    """``columns``: (header, key, format spec) each; text columns (spec ``""``) left-aligned,
    figures right-aligned; a rule under the header."""
    body = [[cell(row.get(key), spec) for _, key, spec in columns] for row in rows]
    widths = [max([len(head), *(len(line[i]) for line in body)])
              for i, (head, _, _) in enumerate(columns)]

    def line(cells: list[str]) -> str:
        return "  ".join(text.ljust(width) if not spec else text.rjust(width)
                         for text, width, (_, _, spec) in zip(cells, widths, columns)).rstrip()

    head = line([head for head, _, _ in columns])
    return "\n".join([head, "-" * len(head), *(line(cells) for cells in body)])


def shares_text(shares: dict | None) -> str | None:
    """The shares of agent-steps per safety status (``shields.report.SAFETY_STATUSES``) as
    ``certified/robust/recovering/relaxed/braking`` percentages; None where there are none (an
    unshielded run)."""
    if not shares or not any(shares.values()):
        return None
    return "/".join(f"{100 * (shares.get(k) or 0.0):.1f}" for k in SAFETY_STATUSES)

"""The report's tables as LaTeX, one file per table to ``\\input`` one at a time, and a main file that inputs them.

Each table file holds one booktabs ``tabular`` in a ``table`` float with a ``\\caption`` and a unique
``\\label{tab:<key>}``; the tabular is the argument of :data:`TABULAR_BOX`, which the file defines as the identity
unless the including document defined it already. A column backed by numbers (:class:`Numbers`) is typeset from the
numbers, not from the Markdown text: one number of decimals for the whole column, the smallest that shows the
column's smallest non-zero magnitude with three significant digits (at most :data:`MAX_DECIMALS`), so that values
line up; ``mean $\\pm$ std`` where the column carries standard deviations (Monte Carlo tables: the sample standard
deviation over the seeds, ddof = 1); and, where lower is better (``best="min"``), the lowest value of the column in
bold (every cell that shows the lowest value at the column's decimals). In tables with one row per metric (the side-
by-side comparison, the Monte Carlo statistics) the decimals are chosen per metric, the same in every row of that
metric; relative differences have two decimals (%). Other columns are the report's text, escaped. ``main.tex`` is a
complete document (``article``, ``booktabs``, ``geometry``: A4 landscape, the tables in ``\\scriptsize``) that
``\\input``s every table in the report's order under its section headings, scales a table wider than the page down
to the page width (``graphicx``), and compiles with pdflatex, lualatex or tectonic; the generated files are plain
ASCII.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

__all__ = [
    "LATEX_HEADERS", "MAX_DECIMALS", "TABULAR_BOX", "Numbers", "column_decimals", "format_column", "latex_escape",
    "main_document", "slug", "table_label", "table_tex",
]

MAX_DECIMALS = 6

#: The macro around each tabular: the identity in a table file (``\\providecommand``), so a document that
#: ``\\input``s it can define it first, as ``main.tex`` does to fit wide tables to the page.
TABULAR_BOX = "motorbenchtabular"

#: Display names of the report (report.HEADERS and the controller labels) in LaTeX.
LATEX_HEADERS = {
    "‖u‖₂": r"$\|u\|_2$", "‖Δu‖₂": r"$\|\Delta u\|_2$", "RMSE_τ": r"RMSE$_\tau$", "MAE_τ": r"MAE$_\tau$",
    "e_max,τ": r"$e_{\max,\tau}$", "STD_τ": r"STD$_\tau$", "MPC_p": r"MPC$_p$", "MPC_o": r"MPC$_o$",
}

_LATEX_CHARS = {
    "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
    "{": r"\{", "}": r"\}",
    "~": r"\textasciitilde{}", "^": r"\textasciicircum{}", "–": "--", "−": "$-$", "·": r"$\cdot$",
    "≥": r"$\geq$", "≤": r"$\leq$", "<": r"$<$", ">": r"$>$", "→": r"$\to$", "±": r"$\pm$", "µ": r"$\mu$",
    "τ": r"$\tau$", "Δ": r"$\Delta$", "‖": r"$\|$", "₂": r"$_2$", "\"": "''", "×": r"$\times$", "…": r"\ldots{}",
    "∞": r"$\infty$", "ω": r"$\omega$", "Ω": r"$\Omega$", "≈": r"$\approx$", "°": r"$^\circ$", "²": r"$^2$",
    "é": r"\'e", "—": "---", "’": "'", "‘": "`", "“": "``", "”": "''",
}


def latex_escape(text: object) -> str:
    """Text as LaTeX: the report's display names as math, special characters escaped, the report's non-ASCII
    characters as LaTeX (any other non-ASCII character as ``\\symbol{<code>}``, so a file is always ASCII)."""
    text = str(text)
    if text in LATEX_HEADERS:
        return LATEX_HEADERS[text]
    return "".join(_LATEX_CHARS.get(ch, ch if ord(ch) < 128 else f"\\symbol{{{ord(ch)}}}") for ch in text)


def slug(name: str) -> str:
    """The name reduced to lower-case letters, digits and dashes (``table`` if nothing is left)."""
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-") or "table"


def table_label(name: str) -> str:
    """``tab:`` and :func:`slug` of the name."""
    return "tab:" + slug(name)


def column_decimals(values: Iterable[float], sig: int = 3) -> int:
    """Decimals that give the smallest non-zero finite |value| ``sig`` significant digits (0 .. MAX_DECIMALS)."""
    finite = [abs(v) for v in values if math.isfinite(v) and v != 0]
    if not finite:
        return 0
    return int(min(MAX_DECIMALS, max(0, sig - 1 - math.floor(math.log10(min(finite))))))


@dataclass(frozen=True)
class Numbers:
    """The numbers behind one column of a report table: the values (means over seeds where ``std`` is given),
    their standard deviations, ``best="min"`` where the lowest value is the best, ``signed`` for differences
    (a + before positive values) and a ``unit`` typeset after each number (``"%"``).

    Decimals: ``decimals`` if given, else :func:`column_decimals` of the column, but at least ``min_decimals``.
    In a table with one row per metric, ``groups`` names each row's metric: the decimals are then chosen per
    metric (the same for every row of that metric), and ``min_decimals`` may map a metric to its minimum.
    """

    values: Sequence[float]
    std: Sequence[float] | None = None
    best: str | None = None
    signed: bool = False
    unit: str = ""
    decimals: int | None = None
    groups: Sequence[str] | None = None
    min_decimals: int | Mapping[str, int] = 0

    def __post_init__(self) -> None:
        if self.best not in (None, "min"):
            raise ValueError(f"best must be None or 'min', got {self.best!r}")
        for name, other in (("std", self.std), ("groups", self.groups)):
            if other is not None and len(other) != len(self.values):
                raise ValueError(f"{name} must have one entry per value")

    def row_decimals(self) -> list[int]:
        """The decimals of each row (one number per column, or per metric with ``groups``)."""
        values = [float(v) for v in self.values]
        groups = list(self.groups) if self.groups is not None else [""] * len(values)
        chosen: dict[str, int] = {}
        for group in dict.fromkeys(groups):
            floor = self.min_decimals if isinstance(self.min_decimals, int) else self.min_decimals.get(group, 0)
            found = self.decimals if self.decimals is not None else column_decimals(
                v for v, g in zip(values, groups, strict=True) if g == group)
            chosen[group] = max(found, floor)
        return [chosen[g] for g in groups]


def format_column(numbers: Numbers) -> list[str]:
    """The cells of one numeric column (module docstring); ``--`` where a value is not finite."""
    values = [float(v) for v in numbers.values]
    decimals = numbers.row_decimals()
    shown = [round(v, d) if math.isfinite(v) else math.nan for v, d in zip(values, decimals, strict=True)]
    finite = [v for v in shown if math.isfinite(v)]
    best = min(finite) if numbers.best == "min" and finite else None  # as shown: rounding ties are all bold
    unit = f"\\,{latex_escape(numbers.unit)}" if numbers.unit else ""
    cells = []
    for i, (value, d) in enumerate(zip(values, decimals, strict=True)):
        if not math.isfinite(value):
            cells.append("--")
            continue
        text = f"{value:+.{d}f}" if numbers.signed else f"{value:.{d}f}"
        text = text.replace("-", "$-$") if text.startswith("-") else text
        if numbers.std is not None and math.isfinite(float(numbers.std[i])):
            text += f" $\\pm$ {float(numbers.std[i]):.{d}f}"
        text += unit
        if best is not None and shown[i] == best:
            text = f"\\textbf{{{text}}}"
        cells.append(text)
    return cells


def table_tex(*, title: str, header: Sequence[str], rows: Sequence[Sequence[object]], align: Sequence[str],
              label: str, numbers: Mapping[str, Numbers] | None = None, note: str = "") -> str:
    """One table file: a ``table`` float with caption, label and one booktabs tabular. ``rows`` are the report's
    text cells; the columns named in ``numbers`` (by header) are typeset from their numbers instead."""
    numbers = dict(numbers or {})
    unknown = [name for name in numbers if name not in header]
    if unknown:
        raise ValueError(f"numbers for unknown column(s) {unknown} of table {title!r}")
    columns: list[list[str]] = []
    for j, name in enumerate(header):
        if name in numbers:
            if len(numbers[name].values) != len(rows):
                raise ValueError(f"column {name!r} of table {title!r}: {len(numbers[name].values)} numbers for "
                                 f"{len(rows)} rows")
            columns.append(format_column(numbers[name]))
        else:
            columns.append([latex_escape(row[j]) for row in rows])
    caption = latex_escape(title.rstrip("."))
    if any(n.std is not None for n in numbers.values()):
        caption += r"; mean $\pm$ standard deviation over the seeds"
    if any(n.best == "min" for n in numbers.values()):
        caption += "; the lowest value of each column in bold"
    caption += "."
    if note:
        caption += " " + latex_escape(note)
    lines = [f"% motorbench report: {latex_escape(title)}; needs \\usepackage{{booktabs}}",
             r"\begin{table}[htbp]", r"  \centering",
             f"  \\caption{{{caption}}}", f"  \\label{{{label}}}",
             f"  \\providecommand\\{TABULAR_BOX}[1]{{#1}}%", f"  \\{TABULAR_BOX}{{%",
             f"  \\begin{{tabular}}{{{''.join(align)}}}",
             r"    \toprule", "    " + " & ".join(latex_escape(h) for h in header) + r" \\", r"    \midrule"]
    lines += ["    " + " & ".join(col[i] for col in columns) + r" \\" for i in range(len(rows))]
    lines += [r"    \bottomrule", r"  \end{tabular}}", r"\end{table}", ""]
    return "\n".join(lines)


def main_document(items: Sequence[str | tuple[int, str]], *, title: str = "motorbench report tables") -> str:
    """``main.tex``: a complete document that ``\\input``s the table files in order; an item is a table file's
    stem, or ``(level, text)`` for a section heading (level 1-2: section, 3: subsection)."""
    lines = [f"% {latex_escape(title)}: every table of the report; compile with pdflatex main.tex",
             r"\documentclass{article}", r"\usepackage[T1]{fontenc}", r"\usepackage{booktabs}",
             r"\usepackage[a4paper,landscape,margin=1cm,vmargin=0.7cm]{geometry}",
             "% the tables in a smaller font here (a table file itself leaves the font to the including document);"
             " scriptsize: the longest tables (~45 rows) fit one page",
             r"\makeatletter\renewcommand\@floatboxreset{\reset@font\scriptsize\@setminipage}\makeatother",
             r"\usepackage{graphicx}",
             "% a table wider than the page (the closed-loop order sweep's 22 columns) is scaled down to the page;"
             " a narrower one keeps its size",
             f"\\newcommand\\{TABULAR_BOX}[1]{{\\resizebox{{\\ifdim\\width>\\linewidth\\linewidth\\else\\width\\fi}}"
             "{!}{#1}}",
             r"\begin{document}", ""]
    pending = 0
    for item in items:
        if isinstance(item, tuple):
            level, text = item
            if pending:
                lines.append(r"\clearpage")  # a section's floats are placed before the next section starts
                pending = 0
            lines.append(f"\\{'subsection' if level >= 3 else 'section'}*{{{latex_escape(text)}}}")
        else:
            lines.append(f"\\input{{{item}}}")
            pending += 1
            if pending == 4:  # LaTeX holds at most 18 unplaced floats: never let them pile up
                lines.append(r"\clearpage")
                pending = 0
    lines += ["", r"\end{document}", ""]
    return "\n".join(lines)

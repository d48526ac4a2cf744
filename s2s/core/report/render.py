"""Built tables as Markdown (with their sources and the commands that fill missing cells), CSV or LaTeX."""

from __future__ import annotations

import csv
import io

from s2s.core.report.build import MISSING, Built

FORMATS = ("md", "csv", "latex")


def render(built: Built, fmt: str) -> str:
    return {"md": markdown, "csv": to_csv, "latex": latex}[fmt](built)


def markdown(built: Built) -> str:
    header = built.header
    lines = [f"### {built.table.key}: {built.table.title}", "",
             "| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in built.cells]
    lines.append("")
    used = [f"`{v.ref}`" for v in built.sources if v is not None]
    lines.append("Sources: " + (", ".join(used) if used else "none yet") + ".")
    if built.missing:
        lines += ["", f"{MISSING} to fill:"] + [f"- {' / '.join(row.labels)}: `{row.fill}`" for row in built.missing]
    return "\n".join(lines) + "\n"


def to_csv(built: Built) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([*built.header, "source"])
    for row, version in zip(built.cells, built.sources):
        writer.writerow([*row, version.ref if version else ""])
    return out.getvalue()


def latex(built: Built) -> str:
    columns = "l" * len(built.table.row_headers) + "c" * len(built.table.columns)
    escape = lambda text: text.replace("%", r"\%").replace("±", r"$\pm$").replace("&", r"\&")  # noqa: E731
    lines = [r"\begin{table}[t]", r"  \centering", r"  \small", f"  \\caption{{{escape(built.table.title)}}}",
             f"  \\begin{{tabular}}{{{columns}}}", r"    \hline",
             "    " + " & ".join(rf"\textbf{{{escape(h)}}}" for h in built.header) + r" \\", r"    \hline"]
    lines += ["    " + " & ".join(escape(c) for c in row) + r" \\" for row in built.cells]
    lines += [r"    \hline", r"  \end{tabular}", f"  \\label{{tab:{built.table.key}}}", r"\end{table}"]
    return "\n".join(lines) + "\n"

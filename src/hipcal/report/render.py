"""Markdown and HTML renderers of the report's blocks (:mod:`hipcal.report.blocks`).

:func:`render_markdown` writes plain Markdown (tables as pipe tables, figures
as image links beside the file). :func:`render_html` writes a page that needs
nothing but itself: CSS inline, figures embedded as base64 ``data:`` URIs, no
JavaScript, and a table of contents of the anchored headings under the title.
"""

from __future__ import annotations

import base64
import html
import re

from hipcal.report.blocks import Alert, Block, Figure, Heading, Para, Table

__all__ = ["render_markdown", "render_html"]


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render_markdown(blocks: list[Block]) -> str:
    """The blocks as one Markdown document (inline markup passes through as is)."""
    out: list[str] = []
    for b in blocks:
        if isinstance(b, Heading):
            out.append("#" * b.level + " " + b.text)
        elif isinstance(b, Para):
            out.append(b.text)
        elif isinstance(b, Alert):
            tag = {"severe": "WARNING:", "caution": "Caution:", "info": "Note:"}[b.kind]
            out.append(f"> **{tag}** " + b.text)
        elif isinstance(b, Table):
            lines = []
            if b.caption:
                lines.append(f"**{b.caption}**")
                lines.append("")
            align = b.align or ["l"] * len(b.header)
            lines.append("| " + " | ".join(_md_cell(h) for h in b.header) + " |")
            lines.append("|" + "|".join("---:" if a == "r" else ":---" for a in align) + "|")
            lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in b.rows]
            out.append("\n".join(lines))
        elif isinstance(b, Figure):
            out.append(f"![{b.file}]({b.file})\n\n*{b.caption}*")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def _html_inline(text: str) -> str:
    """Escape, then the two inline markups the blocks use: **bold** and `code`."""
    s = html.escape(text, quote=False)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    return re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", s)


_CSS = """
body { font-family: -apple-system, "Segoe UI", "DejaVu Sans", Helvetica, Arial, sans-serif;
       color: #1d2330; background: #fff; margin: 0; line-height: 1.45; font-size: 15px; }
main { max-width: 1160px; margin: 0 auto; padding: 24px 28px 60px; }
h1 { font-size: 26px; margin: 0 0 14px; border-bottom: 3px solid #2b5797; padding-bottom: 6px; }
h2 { font-size: 20px; margin: 34px 0 10px; color: #2b5797;
     border-bottom: 1px solid #c8d3e6; padding-bottom: 3px; }
p { margin: 8px 0; }
code { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 13px;
       background: #f1f3f7; padding: 0 3px; border-radius: 3px; word-break: break-all; }
nav { font-size: 13px; margin: 0 0 12px; color: #555; }
nav a { color: #2b5797; text-decoration: none; margin-right: 12px; }
.warning { border-left: 6px solid #e0a100; background: #fff6db; padding: 9px 14px;
           margin: 10px 0; border-radius: 4px; }
.warning.severe { border-left-color: #c62828; background: #fde7e7; font-weight: 600; }
.warning.caution { border-left-color: #e0a100; background: #fff6db; }
.warning.info { border-left-color: #9aa3b0; background: #f3f4f6; color: #3b4250;
                font-size: 14px; }
details > summary { cursor: pointer; font-weight: 600; margin: 8px 0; }
.warning .tag { font-weight: 700; margin-right: 6px; }
.statement { font-size: 16px; }
.scroll { overflow-x: auto; margin: 8px 0 14px; }
table { border-collapse: collapse; font-size: 13px; }
caption { caption-side: top; text-align: left; font-weight: 600; padding: 4px 0; }
th, td { border: 1px solid #d4d9e2; padding: 3px 7px; vertical-align: top; }
th { background: #e9eef7; text-align: left; font-weight: 600; }
tbody tr:nth-child(even) { background: #f7f9fc; }
td.r { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap;
       font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 12px; }
table.wide { font-size: 12px; }
table.wide td.l { white-space: nowrap; }
figure { margin: 18px 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #e1e5ec; }
figcaption { font-size: 13px; color: #444; margin-top: 4px; }
"""


def render_html(blocks: list[Block], images: dict[str, bytes], title: str) -> str:
    """The blocks as one self-contained HTML page.

    Parameters
    ----------
    blocks : list of Block
    images : dict of str to bytes
        PNG bytes of every :class:`Figure` block, by file name.
    title : str
        The page title.
    """
    body: list[str] = []
    toc = [(b.anchor, b.text) for b in blocks if isinstance(b, Heading) and b.anchor]
    for b in blocks:
        if isinstance(b, Heading):
            anchor = f' id="{b.anchor}"' if b.anchor else ""
            body.append(f"<h{b.level}{anchor}>{_html_inline(b.text)}</h{b.level}>")
            if b.level == 1 and toc:
                body.append("<nav>" + "".join(f'<a href="#{a}">{html.escape(t)}</a>'
                                              for a, t in toc) + "</nav>")
        elif isinstance(b, Para):
            cls = ' class="statement"' if b.lead else ""
            pid = f' id="{b.anchor}"' if b.anchor else ""
            body.append(f"<p{pid}{cls}>{_html_inline(b.text)}</p>")
        elif isinstance(b, Alert):
            kind = b.kind
            tag = {"severe": "Warning", "caution": "Caution", "info": "Note"}[kind]
            role = ' role="alert"' if kind != "info" else ' role="note"'
            body.append(f'<div class="warning {kind}"{role}>'
                        f'<span class="tag">{tag}:</span>{_html_inline(b.text)}</div>')
        elif isinstance(b, Table):
            align = b.align or ["l"] * len(b.header)
            cap = f"<caption>{_html_inline(b.caption)}</caption>" if b.caption else ""
            head = "".join(f"<th>{_html_inline(h)}</th>" for h in b.header)
            rows = "\n".join("<tr>" + "".join(
                f'<td class="{a}">{_html_inline(c)}</td>' for a, c in zip(align, row,
                                                                           strict=True))
                + "</tr>" for row in b.rows)
            wide = ' class="wide"' if b.wide else ""
            tid = f' id="{b.anchor}"' if b.anchor else ""
            table = (f'<div class="scroll"><table{tid}{wide}>{cap}<thead><tr>{head}</tr>'
                     f"</thead>\n<tbody>\n{rows}\n</tbody></table></div>")
            if b.collapsed:
                table = (f"<details><summary>{_html_inline(b.caption or 'table')} "
                         f"({len(b.rows)} rows; click to open)</summary>{table}</details>")
            body.append(table)
        elif isinstance(b, Figure):
            data = base64.b64encode(images[b.file]).decode("ascii")
            body.append(f'<figure><img alt="{html.escape(b.file)}" '
                        f'src="data:image/png;base64,{data}">'
                        f"<figcaption>{_html_inline(b.caption)}</figcaption></figure>")
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
            "<main>\n" + "\n".join(body) + "\n</main>\n</body>\n</html>\n")

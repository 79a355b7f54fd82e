"""A static one-page HTML report (no server, no JavaScript): tables, images, text.

`page` assembles sections; every image is a relative link to a PNG beside the page,
and every piece of text is escaped.
"""

from __future__ import annotations

import html
import os
from pathlib import Path

STYLE = """
body { font-family: sans-serif; max-width: 1200px; margin: 1em auto; padding: 0 1em;
       color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; border-bottom: 1px solid #ccc; }
h3 { font-size: 1em; }
table { border-collapse: collapse; font-size: 0.8em; margin: 0.5em 0; }
td, th { border: 1px solid #ccc; padding: 2px 6px; text-align: right; }
th { background: #eee; } td.text { text-align: left; }
pre { background: #f6f6f6; padding: 0.5em; font-size: 0.8em; overflow-x: auto; }
figure { display: inline-block; margin: 0.5em; vertical-align: top; }
figcaption { font-size: 0.8em; color: #555; }
img { max-width: 100%; border: 1px solid #ddd; }
figure.plot img { max-width: 560px; }
.bad { color: #b00; } .good { color: #070; }
"""


def esc(value) -> str:
    """`value` as escaped HTML text."""
    return html.escape(str(value))


def cell(value) -> str:
    if isinstance(value, float):
        return f"<td>{value:.4g}</td>"
    if isinstance(value, (int,)) and not isinstance(value, bool):
        return f"<td>{value}</td>"
    return f'<td class="text">{esc(value)}</td>'


def table(rows: list[dict]) -> str:
    """An HTML table of dicts that share their keys (the first row's keys are the header)."""
    if not rows:
        return "<p>(none)</p>"
    keys = list(rows[0])
    head = "".join(f"<th>{esc(k)}</th>" for k in keys)
    body = "".join("<tr>" + "".join(cell(r.get(k, "")) for k in keys) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def image(path: Path, page_dir: Path, caption: str = "", css: str = "") -> str:
    """A figure linking `path` relative to the page's folder, captioned with its
    file name (and `caption`); css "plot" draws it two to a row."""
    link = Path(os.path.relpath(Path(path).resolve(), Path(page_dir).resolve())).as_posix()
    text = esc(Path(path).name) + (f": {esc(caption)}" if caption else "")
    return (f'<figure class="{esc(css)}"><img src="{esc(link)}" alt="{esc(Path(path).name)}">'
            f"<figcaption>{text}</figcaption></figure>")


def preformatted(text: str) -> str:
    return f"<pre>{esc(text)}</pre>"


def paragraph(text: str, css: str = "") -> str:
    return f'<p class="{css}">{esc(text)}</p>' if css else f"<p>{esc(text)}</p>"


def page(title: str, sections: list[tuple[str, str]]) -> str:
    """The whole page: a title and (heading, HTML body) sections."""
    parts = [f"<h2>{esc(h)}</h2>\n{body}" for h, body in sections]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{esc(title)}</title><style>{STYLE}</style></head>\n"
            f"<body><h1>{esc(title)}</h1>\n" + "\n".join(parts) + "\n</body></html>\n")


__all__ = ["esc", "image", "page", "paragraph", "preformatted", "table"]

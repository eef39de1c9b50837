"""The HTML of every rvd report page (rvd-report, rvd-mc report): one style, one table, one figure.

Pages are self-contained (styles inline, figures as PNG data URIs) and never wider than the
window: long cells wrap, wide tables scroll in their own box.
"""
from __future__ import annotations

import base64
import datetime as _dt
import html
import io
from pathlib import Path

CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.9em; }
.wide { overflow-x: auto; max-width: 100%; }
table.bags { table-layout: fixed; width: 100%; }
table.bags td { overflow-wrap: anywhere; text-align: left; font-size: 0.85em; }
table.bags col.long { width: 22%; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; vertical-align: top; }
th:first-child, td:first-child { text-align: left; }
thead th { background: #f0f0f0; }
pre { background: #f7f7f7; padding: 0.6em; overflow-x: auto; font-size: 0.85em; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #555; }
"""

esc = html.escape


def table(header: list[str], rows: list[list[str]], cls: str = "", cols: str = "") -> str:
    """A table; ``cls`` its class; ``cols`` a <colgroup> body. Tables other than ``bags`` scroll in their box."""
    head = "".join(f"<th>{esc(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in row) + "</tr>" for row in rows)
    out = (f'<table{f" class={cls!r}" if cls else ""}>{f"<colgroup>{cols}</colgroup>" if cols else ""}'
           f"<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
    return out if cls == "bags" else f'<div class="wide">{out}</div>'


def png_data(png: bytes) -> str:
    """PNG bytes as base64 text for a data URI."""
    return base64.b64encode(png).decode("ascii")


def figure_png(fig, dpi: int = 100) -> bytes:
    """A matplotlib figure as PNG bytes (the figure is closed)."""
    import matplotlib.pyplot as plt
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


def figure(png: bytes | Path, alt: str, caption: str = "") -> str:
    """A <figure> with the PNG (bytes or a file) inline, and its caption."""
    data = png_data(Path(png).read_bytes() if isinstance(png, Path) else png)
    cap = f"<figcaption>{caption}</figcaption>" if caption else ""
    return f'<figure><img alt="{esc(alt)}" src="data:image/png;base64,{data}">{cap}</figure>'


def generated_line(tool: str, version: str, what: str) -> str:
    """'Generated <now> by <tool> <version> <what>' (``what`` is HTML)."""
    now = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
    return f"<p>Generated {esc(now)} by {esc(tool)} {esc(version)} {what}</p>"


def page(title: str, parts: list[str]) -> str:
    """The whole document."""
    head = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
            f"<title>{esc(title)}</title><style>{CSS}</style></head><body>"]
    return "\n".join(head + parts + ["</body></html>"]) + "\n"

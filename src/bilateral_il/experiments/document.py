"""The report's document model: a list of blocks rendered to Markdown and to HTML.

Both renderings come from the same blocks, so ``report.md`` and ``report.html`` always say
the same thing; the HTML adds a colour scale to rate cells (:class:`_Cell` ``cls``) and a
small script that marks images that did not load (``data-broken-images`` on ``<body>``).
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from bilateral_il.evaluation.stats import CELL_SUCCESS_RATE


@dataclass(frozen=True)
class _Cell:
    """A table cell with an HTML class (colour) and tooltip; Markdown shows the text only."""

    text: str
    cls: str = ""
    title: str = ""
    lines: tuple[str, ...] = ()
    """HTML only: the cell as these lines (shorter than ``text`` on one line)."""
    href: str = ""
    """A link (relative to the report), e.g. a clip."""


def _text(c: str | _Cell) -> str:
    return c.text if isinstance(c, _Cell) else c


class _Doc:
    """Blocks rendered to Markdown and to HTML."""

    def __init__(self) -> None:
        self.blocks: list[tuple[str, Any]] = []

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", (level, text)))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def ul(self, items: Sequence[str]) -> None:
        self.blocks.append(("ul", list(items)))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str | _Cell]], cls: str = "") -> None:
        self.blocks.append(("table", (list(header), [list(r) for r in rows], cls)))

    def img(self, src: str, caption: str) -> None:
        self.blocks.append(("img", (src, caption)))

    def video(self, src: str, caption: str) -> None:
        """A clip: HTML ``<video>`` (loaded when played), Markdown a link."""
        self.blocks.append(("video", (src, caption)))

    def legend(self) -> None:
        """The colour scale of rate cells (HTML only; Markdown cells carry ✓/− and k/n)."""
        self.blocks.append(("legend", None))

    def details(self, summary: str) -> None:
        """Start a collapsible part (HTML ``<details>``; Markdown: a bold line); end with :meth:`end`."""
        self.blocks.append(("details", summary))

    def end(self) -> None:
        self.blocks.append(("end", None))

    def markdown(self) -> str:
        out: list[str] = []
        for kind, v in self.blocks:
            if kind == "h":
                out.append("#" * v[0] + " " + v[1])
            elif kind == "p":
                out.append(v)
            elif kind == "ul":
                out.append("\n".join(f"- {item}" for item in v))
            elif kind == "table":
                header, rows, _ = v

                def esc(c: str | _Cell) -> str:
                    text = _text(c).replace("|", "\\|")
                    return f"[{text}]({c.href})" if isinstance(c, _Cell) and c.href else text

                lines = ["| " + " | ".join(map(esc, header)) + " |",
                         "|" + "|".join("---" for _ in header) + "|"]  # fmt: skip
                lines += ["| " + " | ".join(map(esc, r)) + " |" for r in rows]
                out.append("\n".join(lines))
            elif kind == "img":
                out.append(f"![{v[1]}]({v[0]})\n\n*{v[1]}*")
            elif kind == "video":
                out.append(f"[▶ {v[1]}]({v[0]})")
            elif kind == "details":
                out.append(f"**{v}**")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        e = html.escape
        body: list[str] = []
        for kind, v in self.blocks:
            if kind == "h":
                body.append(f"<h{v[0]}>{e(v[1])}</h{v[0]}>")
            elif kind == "p":
                body.append(f"<p>{e(v)}</p>")
            elif kind == "ul":
                body.append("<ul>" + "".join(f"<li>{e(i)}</li>" for i in v) + "</ul>")
            elif kind == "table":
                header, rows, cls = v
                head = "".join(f"<th>{e(c)}</th>" for c in header)

                def td(c: str | _Cell) -> str:
                    if not isinstance(c, _Cell):
                        return f"<td>{e(c)}</td>"
                    attrs = f' class="{e(c.cls, quote=True)}"' if c.cls else ""
                    attrs += f' title="{e(c.title, quote=True)}"' if c.title else ""
                    inner = "<br>".join(map(e, c.lines)) if c.lines else e(c.text)
                    if c.href:
                        inner = f'<a href="{e(c.href, quote=True)}">{inner}</a>'
                    return f"<td{attrs}>{inner}</td>"

                trs = "".join("<tr>" + "".join(td(c) for c in r) + "</tr>" for r in rows)
                tcls = f' class="{e(cls, quote=True)}"' if cls else ""
                body.append(
                    f'<div class="scroll"><table{tcls}><thead><tr>{head}</tr></thead>'
                    f"<tbody>{trs}</tbody></table></div>"
                )
            elif kind == "img":
                body.append(
                    f'<figure><img src="{e(v[0], quote=True)}" alt="{e(v[1], quote=True)}">'
                    f"<figcaption>{e(v[1])}</figcaption></figure>"
                )
            elif kind == "video":
                body.append(
                    f'<figure><video controls preload="none" width="320" src="{e(v[0], quote=True)}">'
                    f'<a href="{e(v[0], quote=True)}">{e(v[1])}</a></video>'
                    f"<figcaption>{e(v[1])}</figcaption></figure>"
                )
            elif kind == "legend":
                swatches = (
                    "".join(f'<span class="rate r{i}">{10 * i} %</span>' for i in range(0, 11, 2))
                    + '<span class="rate rnone">no runs</span>'
                )
                body.append(
                    f'<p class="legend">Share of runs that succeeded: {swatches} '
                    f"(✓ at ≥ {100 * CELL_SUCCESS_RATE:.0f} %; a thick border marks a cell where our mark "
                    "differs from the paper's)</p>"
                )
            elif kind == "details":
                body.append(f"<details><summary>{e(v)}</summary>")
            elif kind == "end":
                body.append("</details>")
        # rate cells: red (0 %) → orange → yellow (70 %) below the ✓ threshold, greens from 80 %
        hues = [0, 8, 16, 24, 32, 40, 48, 56, 100, 112, 125]
        scale = "".join(f".r{i}{{background:hsl({hue},75%,80%)}}" for i, hue in enumerate(hues))
        css = (
            "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;"
            "line-height:1.4}table{border-collapse:collapse;margin:1em 0;font-size:0.85em}"
            "th,td{border:1px solid #bbb;padding:3px 7px;text-align:left;vertical-align:top}"
            "th{background:#eee}img{max-width:100%}figcaption{font-style:italic}"
            ".scroll{overflow-x:auto}td:first-child{white-space:nowrap}"
            ".rate{white-space:nowrap}.rnone{background:#f4f4f4;color:#888}"
            "td.differs{outline:3px solid #333;outline-offset:-3px}"
            ".legend span{display:inline-block;padding:1px 8px;margin:0 2px;border:1px solid #bbb}"
            "details{margin:1em 0}summary{cursor:pointer;font-weight:bold}"
            "img.broken{outline:3px dashed red;min-width:60px;min-height:20px}" + scale
        )
        # Marks images that did not load (also read by the headless-browser test).
        script = (
            "<script>window.addEventListener('load',function(){var bad=[];"
            "Array.prototype.forEach.call(document.images,function(i){"
            "if(!(i.complete&&i.naturalWidth>0)){bad.push(i);i.classList.add('broken');"
            "i.insertAdjacentText('afterend',' [image did not load: '+i.getAttribute('src')+']');}});"
            "document.body.setAttribute('data-images',String(document.images.length));"
            "document.body.setAttribute('data-broken-images',String(bad.length));});</script>"
        )
        return (
            '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{e(title)}</title><style>{css}</style>{script}</head><body>\n"
            + "\n".join(body)
            + "\n</body></html>\n"
        )

"""A report document (headings, paragraphs, bullets, tables, images) rendered to Markdown and HTML,
and the axis label of a scenario key (with its unit)."""
from __future__ import annotations

import html
import re

from twin.scenario import SCHEMA


def factor_label(key: str) -> str:
    f = SCHEMA.get(key)
    return f"{key} [{f.unit}]" if f is not None and f.unit else key


class Doc:
    def __init__(self):
        self.blocks: list[tuple] = []

    def h(self, level: int, text: str):
        self.blocks.append(("h", level, text))

    def p(self, text: str):
        self.blocks.append(("p", text))

    def img(self, src: str, alt: str):
        self.blocks.append(("img", src, alt))

    def bullets(self, items: list[str]):
        self.blocks.append(("ul", list(items)))

    def table(self, head: list[str], rows: list[list[str]]):
        self.blocks.append(("table", head, rows))

    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            if b[0] == "h":
                out.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                out.append(b[1])
            elif b[0] == "img":
                out.append(f"![{b[2]}]({b[1]})")
            elif b[0] == "ul":
                out.append("\n".join(f"- {item}" for item in b[1]))
            else:
                cell = lambda s: str(s).replace("|", "\\|")
                lines = ["| " + " | ".join(cell(c) for c in b[1]) + " |",
                         "|" + "|".join("---" for _ in b[1]) + "|"]
                lines += ["| " + " | ".join(cell(c) for c in r) + " |" for r in b[2]]
                out.append("\n".join(lines))
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        def inline(s: str) -> str:
            s = html.escape(s)
            s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
            return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", s)
        body = []
        for b in self.blocks:
            if b[0] == "h":
                body.append(f"<h{b[1]}>{inline(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                body.append(f"<p>{inline(b[1])}</p>")
            elif b[0] == "img":
                body.append(f'<img src="{html.escape(b[1])}" alt="{html.escape(b[2])}">')
            elif b[0] == "ul":
                body.append("<ul>" + "".join(f"<li>{inline(item)}</li>" for item in b[1]) + "</ul>")
            else:
                head = "".join(f"<th>{inline(str(c))}</th>" for c in b[1])
                rows = "".join("<tr>" + "".join(f"<td>{inline(str(c))}</td>" for c in r) + "</tr>" for r in b[2])
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
        style = ("body{font-family:sans-serif;max-width:1000px;margin:2em auto;padding:0 1em;color:#222}"
                 "table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;"
                 "padding:.2em .6em;text-align:right}th{background:#f3f3f3}img{max-width:100%}"
                 "td:first-child,th:first-child{text-align:left}"
                 "code{background:#f3f3f3;padding:0 .2em}")
        return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
                f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")

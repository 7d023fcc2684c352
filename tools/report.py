"""Self-contained HTML reports: every image and chart embedded as a base64 PNG, no external files."""

from __future__ import annotations

import base64
import html
import io
import os
from pathlib import Path

import numpy as np
from hullsplat.hull.dataset import atomic_write_bytes, encode_png

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f3f3f3; } td:first-child, th:first-child { text-align: left; }
figure { display: inline-block; margin: 0.3em; text-align: center; }
figcaption { font-size: 0.85em; color: #555; } img { image-rendering: pixelated; max-width: 100%; }
.row { display: flex; flex-wrap: wrap; gap: 0.4em; align-items: flex-start; }
"""


def _png_data_uri(image: np.ndarray) -> str:
    return "data:image/png;base64," + base64.b64encode(encode_png(image)).decode()


class Report:
    """Builds one HTML page block by block.

    Images are (H, W) or (H, W, 3) uint8 RGB (convert linear float images with
    ``hull.dataset.linear_to_srgb8`` first).
    """

    def __init__(self, title: str):
        self.title = title
        self._blocks: list[str] = []

    def heading(self, text: str) -> None:
        self._blocks.append(f"<h2>{html.escape(text)}</h2>")

    def paragraph(self, text: str) -> None:
        self._blocks.append(f"<p>{html.escape(text)}</p>")

    def table(self, header: list[str], rows: list[list]) -> None:
        def cell(v):
            if isinstance(v, float):
                return f"{v:.4g}"
            return html.escape(str(v))

        head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
        body = "".join(
            "<tr>" + "".join(f"<td>{cell(v)}</td>" for v in row) + "</tr>" for row in rows
        )
        self._blocks.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")

    def images(self, items: list[tuple[np.ndarray, str]], width: int | None = None) -> None:
        """A row of captioned images."""
        style = f' style="width:{width}px"' if width else ""
        figs = "".join(
            f'<figure><img src="{_png_data_uri(img)}" alt="{html.escape(cap)}"{style}>'
            f"<figcaption>{html.escape(cap)}</figcaption></figure>"
            for img, cap in items
        )
        self._blocks.append(f'<div class="row">{figs}</div>')

    def chart(self, figure) -> None:
        """Embed a matplotlib figure (closed afterwards)."""
        import matplotlib.pyplot as plt

        buf = io.BytesIO()
        figure.savefig(buf, format="png", dpi=100, bbox_inches="tight")
        plt.close(figure)
        uri = "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()
        self._blocks.append(f'<figure><img src="{uri}" alt="chart"></figure>')

    def html(self) -> str:
        return (
            '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{html.escape(self.title)}</title><style>{_STYLE}</style></head><body>"
            f"<h1>{html.escape(self.title)}</h1>" + "\n".join(self._blocks) + "</body></html>\n"
        )

    def save(self, path: str | os.PathLike) -> Path:
        # a name that is not UTF-8 (a folder's, in the text) is shown with U+FFFD in its place
        text = self.html().encode("utf-8", "surrogateescape").decode("utf-8", "replace")
        return atomic_write_bytes(path, text.encode())


def new_figure(width_in: float = 8.0, height_in: float = 3.2):
    """A matplotlib figure on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(width_in, height_in))

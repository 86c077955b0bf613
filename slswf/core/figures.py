"""Figures without pyplot: a `matplotlib.figure.Figure` needs no backend and is not registered with
pyplot, so slswf never switches the backend of the program it runs in (a notebook keeps its inline
display and shows a returned figure once) and nothing has to be closed."""
from __future__ import annotations

from io import BytesIO
from pathlib import Path
from typing import Any

import matplotlib.figure


class Figure(matplotlib.figure.Figure):
    """A matplotlib Figure that shows itself in a notebook (IPython's inline display registers
    itself only once pyplot is imported; slswf never imports pyplot)."""

    def _repr_png_(self) -> bytes:
        buf = BytesIO()
        self.savefig(buf, format="png", dpi=110)
        return buf.getvalue()


def subplots(nrows: int = 1, ncols: int = 1, figsize: tuple[float, float] = (6, 4),
             margins: tuple[float, float, float, float] | None = None, gaps: tuple[float, float] | None = None,
             **kw: Any) -> tuple[Figure, Any]:
    """Like pyplot.subplots with constrained layout, or with fixed `margins` (left, right, bottom,
    top, in inches) and `gaps` between the axes (across, down, in inches) for the figures every
    case and sweep draws: constrained layout measures every label before drawing, a third to a
    half of a simple figure's cost."""
    if margins is None:
        fig = Figure(figsize=figsize, layout="constrained")
        return fig, fig.subplots(nrows, ncols, **kw)
    fig = Figure(figsize=figsize)
    left, right, bottom, top = margins
    w, h = figsize
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h)
    if gaps is not None:  # (else matplotlib's: a fifth of an axes)
        ax_w = (w - left - right - (ncols - 1) * gaps[0]) / ncols  # matplotlib takes the gaps as fractions of an axes
        ax_h = (h - bottom - top - (nrows - 1) * gaps[1]) / nrows
        fig.subplots_adjust(wspace=gaps[0] / ax_w, hspace=gaps[1] / ax_h)
    return fig, fig.subplots(nrows, ncols, **kw)


# zlib level 1, not PIL's 6: the PNG's encoding took a third of a simple figure's save (66 against
# 46 ms for a line plot at 130 dpi), for files a fifth larger
PNG = {"compress_level": 1}


def save(fig: Figure, path: Path, dpi: int = 130) -> Path:
    fig.savefig(path, dpi=dpi, pil_kwargs=PNG)
    return path

"""Output helpers shared by the scenes: figures written atomically."""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["save_figure"]


def save_figure(fig, path, dpi: int = 120) -> Path:
    """Write a matplotlib figure to ``path`` (PNG) atomically and close it.

    The figure is laid out (``tight_layout``), saved to a temporary file beside
    ``path`` (named with the process id, so parallel workers never share one) and
    renamed: a reader never sees a half-written image.
    """
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.tight_layout()
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    os.replace(tmp, path)
    return path

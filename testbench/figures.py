"""Saving a matplotlib figure as every ``--plot`` / ``--out-prefix`` of the CLI does: the
file written at the given dpi, the figure closed whatever happens, an unwritable path bad
input naming the flag (``review``, ``poincare``, ``biped-plots``)."""

from __future__ import annotations

from pathlib import Path

from .errors import InputError


def save_figure(plt, fig, path: str | Path, flag: str, dpi: int) -> None:
    """``fig.savefig(path)``; OSError -> InputError "FLAG: cannot write PATH: why"."""
    try:
        fig.savefig(path, dpi=dpi)
    except OSError as e:
        raise InputError(f"{flag}: cannot write {path}: {e.strerror or e}") from None
    finally:
        plt.close(fig)


__all__ = ["save_figure"]

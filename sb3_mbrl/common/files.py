"""Writing result files so that an interrupted run leaves the last good one intact (temporary file + rename)."""

import os
from pathlib import Path


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_text(text)
    os.replace(temporary, path)


def pickle_atomic(path: Path, value: object) -> None:
    """``pickle.dump(value)`` to ``path`` atomically."""
    import pickle

    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with temporary.open("wb") as file:
        pickle.dump(value, file)
    os.replace(temporary, path)


def torch_save_atomic(path: Path, value: object) -> None:
    """``torch.save(value)`` to ``path`` atomically (its folder created)."""
    import torch as th

    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    th.save(value, temporary)
    os.replace(temporary, path)


def save_figure_atomic(fig, path: Path, dpi: int = 110) -> None:
    """``fig.savefig(path)`` atomically, then close the figure."""
    import matplotlib.pyplot as plt

    temporary = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    fig.savefig(temporary, dpi=dpi)
    plt.close(fig)
    os.replace(temporary, path)


def write_csv_atomic(path: Path, rows: list[dict], fields: list[str] | None = None) -> None:
    """Rows (dicts) as a CSV with a header (``fields``, default the first row's keys), atomically."""
    fields = fields or list(rows[0])
    lines = [",".join(fields)] + [",".join(str(row.get(field, "")) for field in fields) for row in rows]
    write_atomic(path, "\n".join(lines) + "\n")

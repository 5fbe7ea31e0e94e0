"""The run's log: ``log.csv`` (a row per logged step, a header an older run's log is brought up to) and its plot,
``loss.png``.
"""

from __future__ import annotations

import csv
from pathlib import Path

from kinetween.errors import ConfigError, write_error
from kinetween.fileio import atomic_open, atomic_path


def _plot(csv_path: Path, png_path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(csv_path.open()))
    if not rows:
        return
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    steps = [int(r["step"]) for r in rows]
    ax.plot(steps, [float(r["loss"]) for r in rows], lw=0.6, alpha=0.6, label="train loss")
    val = [(int(r["step"]), float(r["val_loss"])) for r in rows if r["val_loss"]]
    if val:
        ax.plot(*zip(*val), "o-", ms=3, label="validation loss (EMA)")
    ax.set_xlabel("step"), ax.set_ylabel("weighted sum of the RMSE terms"), ax.set_yscale("log"), ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    try:
        with atomic_path(png_path, ".png") as tmp:  # savefig goes by the extension
            fig.savefig(tmp)
    except OSError as err:  # a full disk: named, the run's checkpoints untouched
        raise write_error(png_path, err) from None
    finally:
        plt.close(fig)


def _append_row(csv_path: Path, fields: list[str], row: dict) -> None:
    try:
        with csv_path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=fields).writerow(row)
    except OSError as err:
        raise write_error(csv_path, err) from None


def _start_log(csv_path: Path, fields: list[str]) -> None:
    """Create the run's log.csv, or bring an older one's header up to ``fields`` (a resumed run of an older
    version): the rows are rewritten under the new header, columns it lacks left empty."""
    if not csv_path.exists():
        try:
            with csv_path.open("w", newline="") as f:
                csv.writer(f).writerow(fields)
        except OSError as err:
            raise write_error(csv_path, err) from None
        return
    try:
        with csv_path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
            f.seek(0)
            header = next(csv.reader(f), [])
    except (UnicodeDecodeError, csv.Error) as err:
        raise ConfigError(f"{csv_path}: not this run's CSV log ({type(err).__name__}: {' '.join(str(err).split())[:120]}); "
                          "move it away to resume (the checkpoints are untouched)") from None
    if header == fields:
        return
    with atomic_open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields + [h for h in header if h not in fields])
        w.writeheader()
        w.writerows(rows)

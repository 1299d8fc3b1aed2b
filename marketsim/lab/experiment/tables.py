"""The experiment folder's tables: their file names, and one way to write a frame as CSV.

Every table is written as the run folders' are (``files.csv_cells``: floats that read back
exactly, booleans as True/False) and atomically, and read back with ``files.read_table``.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from marketsim.files import csv_cells, write_text_atomic

RESULTS_FILE = "results.csv"
EVALUATION_FILE = "evaluation.csv"
REFINER_GAIN_FILE = "refiner_gain.csv"


def write_table(path: Path, frame: pd.DataFrame, columns: Sequence[str]) -> None:
    """Write ``frame``'s ``columns`` to ``path`` as CSV, atomically."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    for row in frame.to_dict("records"):
        writer.writerow(csv_cells({k: _plain(v) for k, v in row.items()}))
    write_text_atomic(path, buffer.getvalue())


def _plain(value: Any) -> Any:
    """numpy scalars as Python numbers, so the cells are written as any other table's."""
    return value.item() if isinstance(value, np.generic) else value

"""The reference's settled seed grid (settled_seed_grid.csv, made by make_settled_table.py)."""

import csv
from pathlib import Path

TABLE = Path(__file__).with_name("settled_seed_grid.csv")


def settled_table() -> dict:
    """``{(n_units, rpm, brake_torque): row}``, each row's values as floats."""
    with open(TABLE) as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    return {(int(r["n_units"]), float(r["rpm"]), float(r["brake_torque"])):
            {k: float(v) for k, v in r.items()} for r in rows}

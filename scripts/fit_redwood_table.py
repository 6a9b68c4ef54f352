"""Fit the package's Redwood distortion stand-in to the official table; write the coefficients, print the errors.

    python scripts/fit_redwood_table.py --table /path/to/redwood-depth-dist-model.npy

Writes only the fitted parameters (``mapless/data/redwood_fit.npz``: Legendre coefficients and the valid-region
boxes), never the official values, and prints one JSON object with the fit's errors against the official table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from mapless.devices import (
    evaluate_redwood_model,
    fit_redwood_model,
    load_redwood_table,
    redwood_fit_errors,
)

DEFAULT_TABLE = "/work/shared/data/redwood-depth-dist-model.npy"
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "mapless" / "data" / "redwood_fit.npz"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", default=DEFAULT_TABLE, help="official redwood-depth-dist-model.npy")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output .npz of the fitted parameters")
    parser.add_argument("--row-degree", type=int, default=4, help="Legendre degree along table rows")
    parser.add_argument("--col-degree", type=int, default=8, help="Legendre degree along table columns")
    args = parser.parse_args(argv)
    try:
        official = load_redwood_table(args.table)
    except ValueError as err:
        print(err, file=sys.stderr)
        return 2
    params = fit_redwood_model(official, args.row_degree, args.col_degree)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(args.out, **params)
    errors = redwood_fit_errors(evaluate_redwood_model(params), official)
    result = {
        "table": str(args.table),
        "out": str(args.out),
        "row_degree": args.row_degree,
        "col_degree": args.col_degree,
        "n_parameters": int(sum(v.size for v in params.values())),
        "valid_box": params["valid_box"].tolist(),
        "invalid_boxes": params["invalid_boxes"].tolist(),
        "errors": errors,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Applies the faults of views that come from a 2D generator (DESIGN.md's fault model, simulated
by meshformer_core/data/faults.py) to a view-set folder; writes a new view-set folder and prints
the model's parameters and each view's drawn values.

    .venv/bin/python benchmarks/faults.py VIEWS OUT [--seed 0]
"""

import argparse
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from meshformer_core.data.faults import Faults, apply_faults, describe  # noqa: E402
from meshformer_core.formats import viewset as views_io  # noqa: E402


def fault_view_set(views_dir: str, out_dir: str, faults: Faults) -> list:
    """Read a view-set folder, apply the faults, write out_dir; returns the drawn values (one
    dict per view)."""
    views = views_io.load_view_set(views_dir)
    faulty, injected = apply_faults(views, faults)
    views_io.write_view_set(faulty, out_dir)
    return injected.rows(views.names)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("views")
    parser.add_argument("out")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    faults = Faults(seed=args.seed)
    print(describe(faults))
    for values in fault_view_set(args.views, args.out, faults):
        print(values)
    return 0


if __name__ == "__main__":
    sys.exit(main())

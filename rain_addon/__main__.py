"""``python -m rain_addon OPTIONS``: the batch entry with bpy as a module (see batch.py)."""

import sys

from .batch import main

if __name__ == "__main__":
    main(sys.argv[1:])

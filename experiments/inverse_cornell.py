"""Recover the Cornell box's red and green wall reflectances and the light's radiance from a
reference image, starting from grey, with Adam (configs/inverse/cornell.yaml).

    python experiments/inverse_cornell.py [configs/inverse/cornell.yaml] [--iterations N]
"""
import sys
from pathlib import Path

from inverse_rendering import main

if __name__ == "__main__":
    args = sys.argv[1:]
    if not args or args[0].startswith("-"):
        args = [str(Path(__file__).resolve().parents[1] / "configs" / "inverse" / "cornell.yaml")] + args
    main(args)

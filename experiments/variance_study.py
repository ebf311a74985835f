"""Run a variance study from a config (same as `mcrender study CONFIG`).

    python experiments/variance_study.py configs/studies/cornell_estimators.yaml
"""
import argparse

from mcrender.study import run_study

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config")
    ap.add_argument("--out", help="output folder (default: the config's `out`)")
    a = ap.parse_args()
    run_study(a.config, a.out)

"""Two `mcrender render` processes at once on this machine, against one alone.

For each thread policy (MCRENDER_THREADS=auto, the default; a fixed 2; and, for comparison,
OMP_WAIT_POLICY=PASSIVE with a fixed 2), it times a render alone (median of 3) and two
identical renders started together, and prints each one's render time and the pair/alone
ratio. Times are the renders' own (`in ... s` of the summary line), without process start-up.

    python benchmarks/shared_cores.py [--res 128] [--spp 32] [--compile 1]

--compile 1 runs every render with MCRENDER_COMPILE=1, loading the fused stages' ahead-of-time
packages, which one untimed render builds first (in outputs/bench/aot_shared).
"""
from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile

POLICIES = {"auto (default)": {}, "fixed 2 threads": {"MCRENDER_THREADS": "2"},
            "fixed 2, OMP_WAIT_POLICY=PASSIVE": {"MCRENDER_THREADS": "2", "OMP_WAIT_POLICY": "PASSIVE"}}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--compile", default=None, help="MCRENDER_COMPILE for every render (default: unset, auto)")
    a = ap.parse_args()
    base = {}
    if a.compile is not None:
        aot = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "outputs", "bench", "aot_shared")
        base = {"MCRENDER_COMPILE": a.compile, "MCRENDER_AOT_DIR": aot}
    out = tempfile.mkdtemp()
    cmd = [sys.executable, "-m", "mcrender", "render", "configs/scenes/cornell_box.yaml", "--resolution",
           str(a.res), str(a.res), "--spp", str(a.spp)]

    def start(env, k):
        e = {**os.environ, **base, **env}
        for key in ("MCRENDER_THREADS", "OMP_WAIT_POLICY"):
            if key not in env:
                e.pop(key, None)
        return subprocess.Popen(cmd + ["--out", f"{out}/r{k}.exr"], env=e, stdout=subprocess.PIPE, text=True)

    def seconds(p):
        text = p.communicate()[0]
        return float(re.search(r" in ([0-9.]+) s", text).group(1))

    if base:  # build (or load) the packages once, untimed
        print(f"warm-up render (MCRENDER_COMPILE={a.compile}): {seconds(start({}, 0)):.2f} s")
    print(f"Cornell box {a.res}x{a.res}, {a.spp} spp, path; {os.cpu_count()} CPUs"
          + (f"; MCRENDER_COMPILE={a.compile}" if base else ""))
    print(f"{'policy':34s} {'alone s':>8s} {'pair s (each)':>16s} {'pair / alone':>13s}")
    for name, env in POLICIES.items():
        alone = statistics.median(seconds(start(env, 0)) for _ in range(3))
        p1, p2 = start(env, 1), start(env, 2)
        pair = (seconds(p1), seconds(p2))
        print(f"{name:34s} {alone:8.2f} {pair[0]:7.2f} {pair[1]:7.2f} {max(pair) / alone:13.2f}")


if __name__ == "__main__":
    main()

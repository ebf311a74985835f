"""The notes' 1D multiple importance sampling example (figures 9-12).

I = ∫_0^1 f(x) g(x) dx with a narrow f (a glossy BRDF lobe) and a broad g (a large light);
densities p_f ∝ f and p_g ∝ g. Compared at equal cost (two samples each):
    p_f only (2 samples), p_g only (2 samples),
    MIS with one sample of each (eq. 15) and weights: arithmetic mean (w = 1/2, the notes' poor
    choice), balance heuristic (eq. 18), power heuristic (β = 2).
Exact variances come from numerical integration (the samplers invert a tabulated CDF, so their
densities are piecewise constant on a fine grid, and the integrals use exactly those densities);
empirical variances come from 10^6 estimates. Figures: f, g, f·g, the densities, and the weighted
contributions w_i f g of each technique.

    python experiments/mis_1d.py [--n 1000000] [--out outputs/mis_1d]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
from mcrender.estimators.heuristics import mis_weights

CELLS = 4096
GL_X, GL_W = np.polynomial.legendre.leggauss(8)


def f(x):
    return np.exp(-((x - 0.35) / 0.04) ** 2) + 0.02


def g(x):
    return 0.3 + np.exp(-((x - 0.6) / 0.15) ** 2)


class Tabulated:
    """Sampling ∝ h on [0, 1] by inverting a piecewise-linear CDF over CELLS equal cells.
    Its exact density is piecewise constant: p(x) = mass(cell) / width."""

    def __init__(self, h):
        edges = np.linspace(0, 1, CELLS + 1)
        a, b = edges[:-1], edges[1:]
        xs = (a[:, None] + b[:, None]) / 2 + (b - a)[:, None] / 2 * GL_X[None]
        mass = (h(xs) * GL_W[None]).sum(1) * (b - a) / 2
        self.p_cell = mass / mass.sum() * CELLS
        self.cdf = np.concatenate([[0.0], np.cumsum(mass) / mass.sum()])

    def sample(self, u):
        i = np.clip(np.searchsorted(self.cdf, u, side="right") - 1, 0, CELLS - 1)
        t = (u - self.cdf[i]) / np.maximum(self.cdf[i + 1] - self.cdf[i], 1e-300)
        return (i + t) / CELLS

    def pdf(self, x):
        return self.p_cell[np.clip((x * CELLS).astype(np.int64), 0, CELLS - 1)]


def weights(kind, pf, pg):
    q = torch.as_tensor(np.stack([pf, pg], -1))
    if kind == "f only":
        return np.ones_like(pf), np.zeros_like(pg)
    if kind == "g only":
        return np.zeros_like(pf), np.ones_like(pg)
    w = mis_weights(q, {"arithmetic mean": "mean", "balance": "balance", "power": "power"}[kind]).numpy()
    return w[..., 0], w[..., 1]


ESTIMATORS = ("f only", "g only", "arithmetic mean", "balance", "power")


def quadrature_nodes():
    edges = np.linspace(0, 1, CELLS + 1)
    a, b = edges[:-1], edges[1:]
    x = ((a[:, None] + b[:, None]) / 2 + (b - a)[:, None] / 2 * GL_X[None]).reshape(-1)
    w = (np.broadcast_to(GL_W[None], (CELLS, GL_X.size)) * ((b - a) / 2)[:, None]).reshape(-1)
    return x, w


def exact(Pf, Pg):
    """Integral I and the exact variance of every estimator at equal cost (2 samples)."""
    x, w = quadrature_nodes()
    fg = f(x) * g(x)
    I = float((fg * w).sum())
    pf, pg = Pf.pdf(x), Pg.pdf(x)
    out = {}
    for k in ESTIMATORS:
        if k == "f only":  # two samples of p_f, averaged
            out[k] = ((fg ** 2 / pf * w).sum() - I ** 2) / 2
        elif k == "g only":
            out[k] = ((fg ** 2 / pg * w).sum() - I ** 2) / 2
        else:  # one sample of each technique, eq. (15) with n_f = n_g = 1
            wf, wg = weights(k, pf, pg)
            v = 0.0
            for wt, p in ((wf, pf), (wg, pg)):
                v += ((wt * fg) ** 2 / p * w).sum() - ((wt * fg * w).sum()) ** 2
            out[k] = v
    return I, out


def estimates(kind, Pf, Pg, n, rng):
    """n independent estimates of I by the named estimator (each uses 2 samples)."""
    X = Pf.sample(rng.random((n, 2)) if kind == "f only" else rng.random(n))
    Y = Pg.sample(rng.random((n, 2)) if kind == "g only" else rng.random(n))
    if kind == "f only":
        return (f(X) * g(X) / Pf.pdf(X)).mean(1)
    if kind == "g only":
        return (f(Y) * g(Y) / Pg.pdf(Y)).mean(1)
    wfx, _ = weights(kind, Pf.pdf(X), Pg.pdf(X))
    _, wgy = weights(kind, Pf.pdf(Y), Pg.pdf(Y))
    return wfx * f(X) * g(X) / Pf.pdf(X) + wgy * f(Y) * g(Y) / Pg.pdf(Y)


def figures(Pf, Pg, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    x = np.linspace(0, 1, 2000)
    fig, ax = plt.subplots(1, 4, figsize=(16, 3.4))
    ax[0].plot(x, f(x), label="f (narrow: BRDF)")
    ax[0].plot(x, g(x), label="g (broad: light)")
    ax[0].plot(x, f(x) * g(x), label="f·g", lw=2)
    ax[0].legend(fontsize=7)
    ax[0].set_title("integrand")
    ax[1].plot(x, Pf.pdf(x), label="p_f ∝ f")
    ax[1].plot(x, Pg.pdf(x), label="p_g ∝ g")
    ax[1].legend(fontsize=7)
    ax[1].set_title("sampling densities")
    for a, k in zip(ax[2:], ("arithmetic mean", "balance")):
        wf, wg = weights(k, Pf.pdf(x), Pg.pdf(x))
        a.plot(x, f(x) * g(x), "k:", label="f·g")
        a.plot(x, wf * f(x) * g(x), label="w_f f g")
        a.plot(x, wg * f(x) * g(x), label="w_g f g")
        a.set_title(f"weighted contributions: {k}")
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "mis_1d.png", dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "outputs" / "mis_1d")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    Pf, Pg = Tabulated(f), Tabulated(g)
    I, ex = exact(Pf, Pg)
    rng = np.random.default_rng(a.seed)
    print(f"I = {I:.6f}   (2 samples per estimate, {a.n} estimates)")
    print(f"{'estimator':18s} {'exact var':>12s} {'empirical var':>14s} {'mean':>10s}")
    for k in ESTIMATORS:
        e = estimates(k, Pf, Pg, a.n, rng)
        print(f"{k:18s} {ex[k]:12.5g} {e.var():14.5g} {e.mean():10.6f}")
    figures(Pf, Pg, a.out)
    print(f"wrote {a.out / 'mis_1d.png'}")


if __name__ == "__main__":
    main()

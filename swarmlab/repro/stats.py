"""Summary statistics and the paper's Mann-Whitney U comparisons for Table IV."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import mannwhitneyu

__all__ = ["ALPHA", "COMPARISONS", "Comparison", "Summary", "compare", "finding", "mann_whitney",
           "summarise"]


@dataclass(frozen=True)
class Summary:
    mean: float
    std: float  # population std (ddof 0), as the run monitor and the bag tools report it
    n: int
    median: float


def summarise(values: np.ndarray) -> Summary:
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return Summary(math.nan, math.nan, 0, math.nan)
    return Summary(float(v.mean()), float(v.std()), int(v.size), float(np.median(v)))


def mann_whitney(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided Mann-Whitney U p-value of samples a and b (NaN if either is empty)."""
    x = np.asarray(a, dtype=np.float64).ravel()
    y = np.asarray(b, dtype=np.float64).ravel()
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    if x.size == 0 or y.size == 0:
        return math.nan
    return float(mannwhitneyu(x, y, alternative="two-sided").pvalue)


@dataclass(frozen=True)
class Comparison:
    """One of the paper's tests: row `a` against row `b`, with the paper's p-value if given."""

    name: str
    a: str
    b: str
    paper_p: float | None
    paper_says: str


# Section IV: the tests the paper reports (keys of rows.ROWS).
COMPARISONS: tuple[Comparison, ...] = (
    Comparison("CC vs CD, 1 robot", "pso-cc-1", "pso-cd-1", 0.32, "not significant"),
    Comparison("CC vs DD, 1 robot", "pso-cc-1", "pso-dd-1", 2.7e-34, "significant"),
    Comparison("CC vs CD, 4 robots", "pso-cc-4", "pso-cd-4", 0.34, "not significant"),
    Comparison("CC vs DD, 4 robots", "pso-cc-4", "pso-dd-4", 9.9e-29, "significant"),
    Comparison("1 learning + 3 avoiding vs 4 learning (CC)", "pso-cc-1+3", "pso-cc-4", 0.44,
               "not significant"),
    Comparison("table-Q vs network-Q, 4 robots", "qtable-4", "qnet-4", None,
               "network significantly higher"),
)


ALPHA = 0.05  # the significance level the paper's verdicts use


def finding(c: Comparison, p: float, median_a: float, median_b: float) -> str:
    """What this run found for comparison `c`, in the paper's words: "significant: <row>
    higher" or "not significant" at `ALPHA`."""
    if not math.isfinite(p):
        return "not computed"
    if p >= ALPHA:
        return "not significant"
    higher = c.a if median_a > median_b else c.b
    return f"significant, {higher} higher"


def compare(samples: dict[str, np.ndarray]) -> list[tuple[Comparison, float]]:
    """The p-value of every comparison whose two rows are in `samples` (per-run values)."""
    return [(c, mann_whitney(samples[c.a], samples[c.b])) for c in COMPARISONS
            if c.a in samples and c.b in samples]

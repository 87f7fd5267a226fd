"""Sine from cosine: the paper's three approximations, exact sqrt, and our improved variants.

Every method maps ``c = cos g`` to ``sin g`` for ``g`` in [0, pi], so the result is
``sin(arccos(|c|))`` and never negative. Inputs are conditioned the same way for every
method (not counted in the operation counts):

* ``|c| > 1`` (interpolation overshoot, +-Inf) is clamped to ``|c| = 1``, giving 0;
* NaN gives NaN (it is never silently turned into a plausible value);
* no floating-point warnings are emitted for any input.

Each method is described by data (``PiecewiseCubic``, ``RangedSeed``, ``Lut``) so that the
OSL shader and the node builder can be generated from the same tables, and each carries its
operation count (``Ops``) next to it. Evaluation happens in the dtype asked for: float64 for
reference work, float32 for the precision OSL and GPU nodes shade in.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Callable

import numpy as np

#: g <= this angle (degrees) holds the visible highlight for every exponent n >= 20:
#: cos^n g >= 1/255 needs g <= arccos(255**(-1/n)) (paper: "within about 40 degrees of H").
HIGHLIGHT_MAX_DEG = float(np.degrees(np.arccos(255.0 ** (-1.0 / 20.0))))


#: Cost model for choosing between approximations, in FMA-equivalents: on GPUs a division or
#: a square root is a special-function op at 1/4 of FMA throughput (NVIDIA's and AMD's SFUs) and a
#: table read is a memory access; everything else counts 1. Measured CPU costs are in the
#: sine report (``perturbed-brdf sine-report``); pass other weights to ``Ops.cost`` to use them.
COST_WEIGHTS: dict[str, float] = {"mul": 1, "add": 1, "cmp": 1, "other": 1, "div": 4, "sqrt": 4, "load": 4}


@dataclass(frozen=True)
class Ops:
    """Scalar operation count of one evaluation (shifts by 2^k counted as multiplies)."""

    mul: int = 0
    add: int = 0
    div: int = 0
    sqrt: int = 0
    cmp: int = 0  # compare-and-select (range choice)
    load: int = 0  # table reads
    other: int = 0  # float-to-int, floor

    @property
    def total(self) -> int:
        return sum(getattr(self, f.name) for f in fields(self))

    def cost(self, weights: dict[str, float] | None = None) -> float:
        """Weighted op count; default weights are COST_WEIGHTS."""
        w = COST_WEIGHTS if weights is None else weights
        return float(sum(w.get(f.name, 1.0) * getattr(self, f.name) for f in fields(self)))

    def __add__(self, other: "Ops") -> "Ops":
        return Ops(**{f.name: getattr(self, f.name) + getattr(other, f.name) for f in fields(self)})

    def as_dict(self) -> dict[str, int]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["total"] = self.total
        return d


@dataclass(frozen=True)
class PiecewiseCubic:
    """``sin ~ ((a3 x + a2) x + a1) x + a0`` with ``x = t - centre`` per range of ``t``.

    ``variable`` is ``"c"`` (the paper: t = cos g) or ``"u"`` (t = 1 - cos g, which keeps the
    cubic well conditioned near cos g = 1). ``upper`` holds the inclusive upper bound of each
    range in ``t`` but the last; ``coeffs`` holds (a3, a2, a1, a0) per range; ``centres``
    (default all 0) the point each range's cubic is expanded about.
    """

    variable: str
    upper: tuple[float, ...]
    coeffs: tuple[tuple[float, float, float, float], ...]
    centres: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        assert self.variable in ("c", "u")
        assert len(self.coeffs) == len(self.upper) + 1
        assert list(self.upper) == sorted(self.upper)
        if self.centres is None:
            object.__setattr__(self, "centres", (0.0,) * len(self.coeffs))
        assert len(self.centres) == len(self.coeffs)

    def centred(self) -> "PiecewiseCubic":
        """The same polynomials expanded about each range's midpoint (float64 Taylor shift).

        In float32 the printed form of the paper's cubic cancels terms of size 1e2-1e5, so
        its result depends on rounding details (a fused multiply-add or not gives answers
        3e-5 apart in range 2); about the midpoint every term is of the size of the result.
        """
        lows = (0.0,) + tuple(self.upper)
        highs = tuple(self.upper) + (1.0,)
        coeffs, centres = [], []
        for (a3, a2, a1, a0), c0, lo, hi in zip(self.coeffs, self.centres, lows, highs):
            m = 0.5 * (lo + hi)
            d = m - c0  # shift from the current centre
            coeffs.append((a3, a2 + 3 * a3 * d, a1 + 2 * a2 * d + 3 * a3 * d * d,
                           ((a3 * d + a2) * d + a1) * d + a0))
            centres.append(m)
        return PiecewiseCubic(self.variable, self.upper, tuple(coeffs), tuple(centres))


@dataclass(frozen=True)
class RangedSeed:
    """A linear seed ``x = a + b S`` chosen by range of ``S = sin^2 g``, then Newton steps.

    ``iteration`` is ``"heron"`` (x -> (x + S/x)/2, converging to sqrt S; one division per
    step) or ``"rsqrt"`` (y -> y (3/2 - S y^2 / 2), converging to 1/sqrt S; no division;
    the result is ``S y``). ``lower`` holds the inclusive lower bound of each range but the
    first (ascending); ``seeds`` holds (a, b) per range.
    """

    iteration: str
    lower: tuple[float, ...]
    seeds: tuple[tuple[float, float], ...]
    steps: int

    def __post_init__(self) -> None:
        assert self.iteration in ("heron", "rsqrt")
        assert len(self.seeds) == len(self.lower) + 1
        assert list(self.lower) == sorted(self.lower)


@dataclass(frozen=True)
class Lut:
    """``samples`` values of sin at ``c = i/(samples-1)``, read with linear interpolation."""

    samples: int = 256

    def table(self, dtype=np.float64) -> np.ndarray:
        c = np.linspace(0.0, 1.0, self.samples)
        # One zero past the end, so c = 1 interpolates without a bounds check.
        return np.append(np.sqrt((1.0 - c) * (1.0 + c)), 0.0).astype(dtype)


# --------------------------------------------------------------------------------------
# The paper's published approximations (coefficients exactly as printed).

PAPER_CUBIC = PiecewiseCubic(
    variable="c",
    upper=(0.89, 0.99, 0.9998),
    coeffs=(
        (-0.845, 0.226, -0.145, 1.0),
        (-147.121, 397.543, -360.144, 109.806),
        (-103700.0, 308600.0, -306200.0, 101300.0),
        (0.0, 0.0, 0.0, 0.0),
    ),
)

#: What the ``cubic`` method evaluates: the same polynomials about each range's midpoint.
PAPER_CUBIC_CENTRED = PAPER_CUBIC.centred()


def _paper_heron2_seeds() -> RangedSeed:
    # Table 1: x0 = 2^-k by range of S; the first step folded: x1 = (1 + 4^k S) / 2^(k+1),
    # i.e. a linear seed a + b S with a = 2^-(k+1), b = 2^(k-1); then one more Heron step.
    lower = (0.003, 0.03, 0.12, 0.5)
    ks = (5, 3, 2, 1, 0)
    return RangedSeed("heron", lower, tuple((2.0 ** -(k + 1), 2.0 ** (k - 1)) for k in ks), 1)


PAPER_HERON2 = _paper_heron2_seeds()

# --------------------------------------------------------------------------------------
# Our improved variants. Coefficients come from scripts/fit_sines.py (minimax fits on dense
# grids, float64); rerun it to reproduce them.

#: Three ranges in u = 1 - c with minimax cubics (abs. error). Fixes the paper's cubic: its
#: third range's rounded coefficients (~1e5) cancel catastrophically (abs. error 0.71), and its
#: last range returns 0 where sin g is still up to 0.02. In u the coefficients stay small and
#: float32 evaluation is stable; one compare fewer pays for the extra subtraction u = 1 - c.
REFIT_CUBIC = PiecewiseCubic(
    variable="u",
    upper=(0.00506, 0.1191),
    coeffs=(
        (1794657.96, -16426.106, 57.0250147, 0.00460925175),
        (241.767609, -62.9937487, 7.50921784, 0.0686728259),
        (0.672544346, -1.95507081, 2.02364385, 0.263505642),
    ),
)

#: Heron-2 with minimax linear seeds and retuned, geometric ranges. The paper's power-of-two
#: seeds save nothing in floating point (a multiply is a multiply), so the first Heron step
#: becomes one fitted a + b S, one multiply cheaper than the paper's (1 + 4^k S) / 2^(k+1).
#: The ranges reach down to S = 1e-5, which removes the paper's 4.8 % error on small S and
#: its 1/128 absolute error at S = 0 (cos g = 1, the centre of every highlight).
TUNED_HERON2 = RangedSeed(
    "heron",
    lower=(1e-05, 0.0001778, 0.003162, 0.05623),
    seeds=((0.000230684376, 390.878921), (0.00311188362, 64.0075899),
           (0.0124798673, 15.9699988), (0.0512301801, 3.84172154),
           (0.216035878, 0.911015744)),
    steps=1,
)

#: Division-free: two Newton steps for 1/sqrt(S) from ranged linear seeds, sin = S * y.
#: Aimed at GPUs, where a division or sqrt is a special-function op at 1/4 of FMA throughput.
#: S * y -> 0 as S -> 0, so the absolute error vanishes at cos g = 1, where Heron's does not.
RSQRT2 = RangedSeed(
    "rsqrt",
    lower=(4.642e-05, 0.0005623, 0.006813, 0.08254),
    seeds=((457.990175, -7818268.01), (111.153949, -138816.533),
           (33.2849904, -3566.52775), (9.56272725, -84.5757012),
           (2.74735704, -2.00560594)),
    steps=2,
)


# --------------------------------------------------------------------------------------
# Evaluation.

def _condition(c, dtype) -> tuple[np.ndarray, np.ndarray]:
    """|c| clamped to [0, 1] in ``dtype``; NaN stays NaN. Returns (a, nan_mask)."""
    a = np.abs(np.asarray(c, dtype=dtype))
    nan = np.isnan(a)
    a = np.minimum(a, dtype(1.0))  # +-Inf -> 1; NaN propagates
    return a, nan


def _one_minus_sq(a: np.ndarray) -> np.ndarray:
    """S = 1 - a^2 as (1 - a)(1 + a): 1 - a is exact for a in [0.5, 1] (Sterbenz)."""
    one = a.dtype.type(1.0)
    return (one - a) * (one + a)


def eval_exact(c, dtype=np.float64) -> np.ndarray:
    a, _ = _condition(c, dtype)
    return np.sqrt(_one_minus_sq(a))


def eval_lut(c, dtype=np.float64, lut: Lut = Lut()) -> np.ndarray:
    a, nan = _condition(c, dtype)
    table = lut.table(dtype)
    x = np.where(nan, dtype(0.0), a) * dtype(lut.samples - 1)
    i = np.floor(x).astype(np.int64)
    f = x - i.astype(dtype)
    t0 = table[i]
    out = t0 + f * (table[i + 1] - t0)
    return np.where(nan, dtype(np.nan), out)


def eval_piecewise_cubic(c, table: PiecewiseCubic, dtype=np.float64) -> np.ndarray:
    a, nan = _condition(c, dtype)
    t = a if table.variable == "c" else dtype(1.0) - a
    idx = np.searchsorted(np.asarray(table.upper, dtype=dtype), np.where(nan, dtype(0.0), t),
                          side="left")
    k = np.asarray(table.coeffs, dtype=dtype)[idx]
    x = t - np.asarray(table.centres, dtype=dtype)[idx]
    out = ((k[..., 0] * x + k[..., 1]) * x + k[..., 2]) * x + k[..., 3]
    return np.where(nan, dtype(np.nan), out)


def eval_ranged_seed(c, table: RangedSeed, dtype=np.float64) -> np.ndarray:
    a, nan = _condition(c, dtype)
    s = _one_minus_sq(a)
    idx = np.searchsorted(np.asarray(table.lower, dtype=dtype), np.where(nan, dtype(0.0), s),
                          side="right")
    seed = np.asarray(table.seeds, dtype=dtype)[idx]
    x = seed[..., 0] + seed[..., 1] * s
    half = dtype(0.5)
    if table.iteration == "heron":
        for _ in range(table.steps):
            x = (x + s / x) * half
        return x
    h = half * s
    for _ in range(table.steps):
        x = x * (dtype(1.5) - h * (x * x))
    return s * x


def eval_heron4(c, dtype=np.float64) -> np.ndarray:
    """The paper's eq. (8): four Heron steps from x0 = 1/4 folded into one division."""
    a, _ = _condition(c, dtype)
    s = _one_minus_sq(a)
    x1 = dtype(0.125) + dtype(2.0) * s
    x1sq = x1 * x1
    r1 = x1sq + s
    r2 = x1sq * s
    r1sq = r1 * r1
    r3 = r1sq + dtype(4.0) * r2
    return (r3 * r3 * dtype(0.125) + dtype(2.0) * r2 * r1sq) / (x1 * r1 * r3)


@dataclass(frozen=True)
class SineMethod:
    """One sine-from-cosine method: its name, evaluator, op count and provenance."""

    name: str
    evaluate: Callable[..., np.ndarray]
    ops: Ops
    source: str  # "exact", "paper" or "ours"
    summary: str
    table: object = None

    def __call__(self, c, dtype=np.float64) -> np.ndarray:
        with np.errstate(all="ignore"):
            return self.evaluate(c, dtype)


def _seed_ops(t: RangedSeed) -> Ops:
    cmp = len(t.lower)
    if t.iteration == "heron":  # S: 2 add 1 mul; seed: 1 mul 1 add; step: div add mul
        return Ops(mul=2 + t.steps, add=3 + t.steps, div=t.steps, cmp=cmp)
    # S; seed; h = S/2; per step y*y, h*(), y*(): 3 mul, 1.5 - (): 1 add; result S*y
    return Ops(mul=4 + 3 * t.steps, add=3 + t.steps, cmp=cmp)


def _make_methods() -> tuple[SineMethod, ...]:
    lut = Lut()
    return (
        SineMethod("exact", eval_exact, Ops(mul=1, add=2, sqrt=1), "exact",
                   "sqrt((1-c)(1+c)): the cancellation-free exact form"),
        SineMethod("lut", lambda c, dtype: eval_lut(c, dtype, lut),
                   Ops(mul=2, add=3, load=2, other=1), "paper",
                   f"table of {lut.samples} samples of sin over c, linear interpolation",
                   lut),
        SineMethod("cubic", lambda c, dtype: eval_piecewise_cubic(c, PAPER_CUBIC_CENTRED, dtype),
                   Ops(mul=3, add=4, cmp=3), "paper",
                   "four-range piecewise cubic in c, published coefficients (evaluated about "
                   "each range's midpoint)", PAPER_CUBIC_CENTRED),
        SineMethod("heron4", eval_heron4, Ops(mul=12, add=6, div=1), "paper",
                   "four Heron steps from x0 = 1/4 in one division (eq. 8)"),
        SineMethod("heron2", lambda c, dtype: eval_ranged_seed(c, PAPER_HERON2, dtype),
                   _seed_ops(PAPER_HERON2) + Ops(mul=1), "paper",
                   "two Heron steps, power-of-two seeds by range of S (Table 1)", PAPER_HERON2),
        SineMethod("cubic_u", lambda c, dtype: eval_piecewise_cubic(c, REFIT_CUBIC, dtype),
                   Ops(mul=3, add=4, cmp=len(REFIT_CUBIC.upper)), "ours",
                   "minimax piecewise cubic in u = 1 - c, three ranges", REFIT_CUBIC),
        SineMethod("heron2_tuned", lambda c, dtype: eval_ranged_seed(c, TUNED_HERON2, dtype),
                   _seed_ops(TUNED_HERON2), "ours",
                   "one Heron step from minimax linear seeds by range of S", TUNED_HERON2),
        SineMethod("rsqrt2", lambda c, dtype: eval_ranged_seed(c, RSQRT2, dtype),
                   _seed_ops(RSQRT2), "ours",
                   "division-free: two Newton steps on 1/sqrt(S), sin = S y", RSQRT2),
    )


SINE_METHODS: tuple[SineMethod, ...] = _make_methods()
SINE_NAMES: tuple[str, ...] = tuple(m.name for m in SINE_METHODS)
_BY_NAME = {m.name: m for m in SINE_METHODS}


def get(name: str) -> SineMethod:
    """The sine method called ``name`` (one of ``SINE_NAMES``)."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown sine method {name!r}; choose one of {', '.join(SINE_NAMES)}") from None


def sin_from_cos(c, method: str = "exact", dtype=np.float64) -> np.ndarray:
    """sin(arccos(|c|)) by the named method, evaluated in ``dtype``."""
    return get(method)(c, dtype)

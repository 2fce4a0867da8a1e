"""More-Thuente line search (More & Thuente 1994, as in MINPACK-2 dcsrch/dcstep).

Finds a step satisfying the strong Wolfe conditions along a descent direction of a 1-D function
phi(step) -> (value, derivative, payload); the payload (here the NDT derivatives at that step)
is handed back with the chosen step so the caller never re-evaluates it."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

Phi = Callable[[float], tuple[float, float, Any]]

_XTRAP_LOWER = 1.1
_XTRAP_UPPER = 4.0


@dataclass
class _Bracket:
    """The interval [stx, sty] of uncertainty with the function values and derivatives at its ends."""

    stx: float
    fx: float
    gx: float
    sty: float
    fy: float
    gy: float
    bracketed: bool = False


@dataclass(frozen=True)
class LineSearchResult:
    step: float
    value: float
    derivative: float
    payload: Any
    evaluations: int


def more_thuente(
    phi: Phi,
    f0: float,
    g0: float,
    step: float,
    step_max: float,
    step_min: float = 0.0,
    ftol: float = 1e-4,
    gtol: float = 0.9,
    xtol: float = 1e-10,
    max_evals: int = 10,
) -> LineSearchResult:
    """Minimise phi along the direction from step 0 (phi(0) = f0, phi'(0) = g0 < 0)."""
    if not g0 < 0.0:
        return LineSearchResult(0.0, f0, g0, None, 0)
    gtest = ftol * g0
    br = _Bracket(0.0, f0, g0, 0.0, f0, g0)
    stage1 = True
    width = step_max - step_min
    width1 = 2.0 * width
    lo, hi = 0.0, step + _XTRAP_UPPER * step
    best: LineSearchResult | None = None
    for n in range(1, max_evals + 1):
        step = min(max(step, step_min), step_max)
        if br.bracketed and (step <= lo or step >= hi or hi - lo <= xtol * hi):
            step = br.stx
        f, g, payload = phi(step)
        trial = LineSearchResult(step, f, g, payload, n)
        ftest = f0 + step * gtest
        if f <= ftest and (best is None or f < best.value):
            best = trial
        if f <= ftest and abs(g) <= gtol * -g0:
            return trial
        if step == step_max and f <= ftest and g <= gtest:
            return trial
        if step == step_min and (f > ftest or g >= gtest):
            break
        if br.bracketed and hi - lo <= xtol * hi:
            break
        if stage1 and f <= ftest and g >= min(ftol, gtol) * g0:
            stage1 = False
        if stage1 and f <= br.fx and f > ftest:
            # the modified function psi = phi - gtest * step keeps stage 1 from stalling
            mod = _Bracket(br.stx, br.fx - br.stx * gtest, br.gx - gtest, br.sty, br.fy - br.sty * gtest,
                           br.gy - gtest, br.bracketed)
            step = _step(mod, step, f - step * gtest, g - gtest, lo, hi)
            br = _Bracket(mod.stx, mod.fx + mod.stx * gtest, mod.gx + gtest, mod.sty, mod.fy + mod.sty * gtest,
                          mod.gy + gtest, mod.bracketed)
        else:
            step = _step(br, step, f, g, lo, hi)
        if br.bracketed:
            if abs(br.sty - br.stx) >= 0.66 * width1:
                step = br.stx + 0.5 * (br.sty - br.stx)
            width1 = width
            width = abs(br.sty - br.stx)
            lo, hi = min(br.stx, br.sty), max(br.stx, br.sty)
        else:
            lo = step + _XTRAP_LOWER * (step - br.stx)
            hi = step + _XTRAP_UPPER * (step - br.stx)
    if best is not None:
        return best
    return LineSearchResult(0.0, f0, g0, None, max_evals)


def _cubic_min(s0: float, f0: float, g0: float, s1: float, f1: float, g1: float) -> float:
    """Minimiser of the cubic interpolating (s0, f0, g0) and (s1, f1, g1)."""
    theta = 3.0 * (f0 - f1) / (s1 - s0) + g0 + g1
    s = max(abs(theta), abs(g0), abs(g1))
    if s == 0.0:
        return 0.5 * (s0 + s1)
    gamma = s * math.sqrt(max(0.0, (theta / s) ** 2 - (g0 / s) * (g1 / s)))
    if s1 < s0:
        gamma = -gamma
    p = (gamma - g0) + theta
    q = ((gamma - g0) + gamma) + g1
    if q == 0.0:
        return 0.5 * (s0 + s1)
    return s0 + (p / q) * (s1 - s0)


def _step(br: _Bracket, stp: float, fp: float, dp: float, lo: float, hi: float) -> float:
    """One safeguarded trial step (dcstep); updates the bracket in place."""
    sgnd = dp * math.copysign(1.0, br.gx)
    if fp > br.fx:
        # higher value: the minimum lies between stx and stp
        stpc = _cubic_min(br.stx, br.fx, br.gx, stp, fp, dp)
        stpq = br.stx + (br.gx / ((br.fx - fp) / (stp - br.stx) + br.gx)) / 2.0 * (stp - br.stx)
        stpf = stpc if abs(stpc - br.stx) < abs(stpq - br.stx) else stpc + (stpq - stpc) / 2.0
        br.bracketed = True
    elif sgnd < 0.0:
        # derivatives of opposite sign: bracketed; cubic or secant step, whichever is farther
        stpc = _cubic_min(stp, fp, dp, br.stx, br.fx, br.gx)
        stpq = stp + (dp / (dp - br.gx)) * (br.stx - stp)
        stpf = stpc if abs(stpc - stp) > abs(stpq - stp) else stpq
        br.bracketed = True
    elif abs(dp) < abs(br.gx):
        # same sign, derivative shrinking: the cubic may have no minimiser beyond stp
        theta = 3.0 * (br.fx - fp) / (stp - br.stx) + br.gx + dp
        s = max(abs(theta), abs(br.gx), abs(dp))
        gamma = s * math.sqrt(max(0.0, (theta / s) ** 2 - (br.gx / s) * (dp / s)))
        if stp > br.stx:
            gamma = -gamma
        p = (gamma - dp) + theta
        q = (gamma + (br.gx - dp)) + gamma
        r = p / q if q != 0.0 else 0.0
        if r < 0.0 and gamma != 0.0:
            stpc = stp + r * (br.stx - stp)
        else:
            stpc = hi if stp > br.stx else lo
        stpq = stp + (dp / (dp - br.gx)) * (br.stx - stp)
        if br.bracketed:
            stpf = stpc if abs(stpc - stp) < abs(stpq - stp) else stpq
            if stp > br.stx:
                stpf = min(stp + 0.66 * (br.sty - stp), stpf)
            else:
                stpf = max(stp + 0.66 * (br.sty - stp), stpf)
        else:
            stpf = stpc if abs(stpc - stp) > abs(stpq - stp) else stpq
            stpf = max(lo, min(hi, stpf))
    else:
        # same sign, derivative not shrinking: step to the far end or the cubic towards sty
        if br.bracketed:
            stpf = _cubic_min(stp, fp, dp, br.sty, br.fy, br.gy)
        else:
            stpf = hi if stp > br.stx else lo
    if fp > br.fx:
        br.sty, br.fy, br.gy = stp, fp, dp
    else:
        if sgnd < 0.0:
            br.sty, br.fy, br.gy = br.stx, br.fx, br.gx
        br.stx, br.fx, br.gx = stp, fp, dp
    return stpf

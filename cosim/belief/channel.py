"""The channel filter: belief fusion that divides out what two UAVs already share (the ``channel`` fusion rule;
docs/method.md, "Radio and fusion").

The paper's rule (eq. 13, 27-28) averages beliefs. Averaged again and again between team mates, a UAV's own
fresh evidence enters the team's belief with a weight of about 1/U, and what it hears back from its team mates
is partly its own old belief: a street it has just seen empty is refilled by the team's consensus (rumour, the
data incest of distributed fusion; docs/results.md measures what it does to calibration). The paper names the
exact remedy, eq. 5: r ∝ p_i · p_j / p_ij, with p_ij the information the two already have in common (a channel
filter, Grime & Durrant-Whyte 1994), and approximates it. This module computes it.

What UAV i and UAV j had in common at their last exchange is the belief they both held then; since then that
common belief has moved with the car's motion model, and i's belief has also taken in i's own camera frames and
what others told it. UAV i carries the common part with its *own particles*: every particle keeps, for each team
mate j, the log of the factors its weight took since the last exchange with j (``lacc[i, j, k]``: the camera
updates, as the log likelihood ratio inside the footprint; the reweighting by fusion with others), so that the
weights w_k / exp(lacc[i, j, k]) are the common belief moved on by the same motion as the particles. At a comms
tick each sender j divides its belief by what it shares with each team mate i, over the cells (edges, or
``comms.bins_m`` bins), from its own particles (:func:`channel_out`: j's news for i, the likelihood ratio of what
j learnt since their last exchange), and receiver i fuses with every team mate j it heard:

    r_i(e) ∝ p̃_i(e) · Π_j p_j(e) / c_ji(e),      p̃ = (1 − ε) p + ε π   (π: the cells by length, ε = channel_floor)

(Dividing at the receiver, q_j / c_ij with c_ij from the receiver's particles, is the same in expectation but
multiplies in the sampling noise of two particle sets at every exchange: a product of noisy estimates drifts
towards a few cells, and at full comms that version read 4.99 times over-confident downtown, measured.)

then eq. 28 (relocation and scaling) as the other rules do; the link's log factors restart at 0 for the senders
it heard (their common belief is now the fused one) and take the fusion's factor for the others. Exact on a
connected team that exchanges at every tick (the common belief is the last fused one); an approximation where
links come and go (a team mate that heard a different set of UAVs at the same tick shares less than assumed).
"""

from __future__ import annotations

import math

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.belief.structs import row_sums

#: the log factor a particle whose weight vanished takes (its share of the common belief is then nothing)
LOG_VANISHED = 700.0


#: a cell's log ratio is kept within ±this (a particle whose common weight vanished would make it infinite)
LOG_RATIO_MAX = 700.0


#: a link whose largest |λ| among its particles with a factor is at most this takes the sparse news (below)
SPARSE_LOG_MAX = 10.0


@numba.njit(cache=True)
def channel_out(j, F, ratio, cell, c, cw, sums):  # pragma: no cover
    """Sender j's news for each team mate i, from its own particles: the log ratio, per cell, of its belief to what
    it shares with i, ``ratio[j, i, e]`` = log Σ_{k in e} w_jk − log Σ_{k in e} w_jk exp(−λ_jik) (0 where j has
    no particle: nothing new). Numerator and denominator come from the same particles, so a cell j's cameras
    did not see since the exchange with i reads exactly 0 and one they saw reads the looks' likelihood ratio,
    with no Monte Carlo noise of two particle sets. ``cell`` holds row j's particles' cells, ``c`` and ``cw`` are
    scratch of B floats; ``sums``, if of B floats, is row j's histogram Σ_{k in e} w_jk as the frame summed it
    (:func:`cosim.belief.frames.frame_row`: the same additions in the same order), else empty.

    Only the particles with a factor since the exchange (λ ≠ 0: those a camera saw, or a fusion with another
    team mate moved) make news, and at a tick after a full exchange they are the last frame's footprints, a
    few per cent of the particles. Where every such |λ| ≤ :data:`SPARSE_LOG_MAX` the news is summed over them
    alone (:func:`_sparse_news`: Σ_{k in e} w_k e^{−λ_k} = Σ_{k in e} w_k − Σ_{k in e, λ_k ≠ 0} w_k (1 − e^{−λ_k}),
    relative error ≤ e^{λ} × 10⁻¹⁶ ≈ 2 × 10⁻¹²), and every other cell reads exactly 0; else over every particle,
    in log space (:func:`_dense_news`, links that have not exchanged for many looks)."""
    U = ratio.shape[1]
    w, lacc = F.w, F.lacc
    N = w.shape[1]
    row_sums(F, j, cell, sums, cw)
    idx = np.empty(N, dtype=np.int64)
    logs = cw[:0]  # (cw's logs, for the dense news: once, when a link first needs them)
    for i in range(U):
        if i == j:
            continue
        out = ratio[j, i]
        # (a team mate whose link took the same factors as an earlier one's, particle for particle, gets the same
        # news: the same numbers through the same arithmetic, copied. At full comms every link is reset at each
        # exchange and takes the same camera factors, so one computation serves all of j's team mates)
        same = -1
        for h in range(i):
            if h != j and _same_factors(lacc, j, h, i):
                same = h
                break
        if same >= 0:
            prev = ratio[j, same]
            for e in range(out.shape[0]):
                out[e] = prev[e]
            continue
        n, big = 0, 0.0  # the particles with weight and a factor since the exchange, and their largest |λ|
        for k in range(N):
            lk = lacc[j, i, k]
            if lk != 0.0 and w[j, k] > 0.0:
                idx[n] = k
                n += 1
                big = max(big, abs(lk))
        if big <= SPARSE_LOG_MAX:
            _sparse_news(j, i, F, ratio, cell, cw, c, idx[:n])
        else:
            if logs.shape[0] == 0:
                logs = np.empty(cw.shape[0])
                for e in range(cw.shape[0]):  # (-inf: no particle of j there)
                    logs[e] = math.log(cw[e]) if cw[e] > 0.0 else -np.inf
            _dense_news(j, i, F, ratio, cell, logs, c)


@numba.njit(cache=True)
def _sparse_news(j, i, F, ratio, cell, cw, d, idx):  # pragma: no cover
    """:func:`channel_out`'s news of sender j for team mate i from the particles ``idx`` with a factor alone (every
    |λ| ≤ :data:`SPARSE_LOG_MAX`); ``cw`` holds Σ_{k in e} w_jk, ``d`` is scratch of B floats."""
    w, lacc = F.w, F.lacc
    out = ratio[j, i]
    for e in range(out.shape[0]):
        out[e] = 0.0
    for t in range(idx.shape[0]):
        d[cell[idx[t]]] = 0.0
    l_last, f_last = 0.0, 0.0  # (the particles mostly took the same factor, a frame's look: the last kept)
    for t in range(idx.shape[0]):
        k = idx[t]
        lk = lacc[j, i, k]
        if lk != l_last:
            l_last = lk
            f_last = -math.expm1(-lk)  # 1 − e^{−λ}
        d[cell[k]] += w[j, k] * f_last
    for t in range(idx.shape[0]):
        e = cell[idx[t]]
        if d[e] != d[e]:  # (NaN: this cell is done)
            continue
        x = 1.0 - d[e] / cw[e]  # Σ_{k in e} w_k e^{−λ_k} / Σ_{k in e} w_k
        out[e] = min(max(-math.log(x), -LOG_RATIO_MAX), LOG_RATIO_MAX) if x > 0.0 else LOG_RATIO_MAX
        d[e] = np.nan


@numba.njit(cache=True)
def _dense_news(j, i, F, ratio, cell, cw, c):  # pragma: no cover
    """:func:`channel_out`'s news of sender j for team mate i over every particle, in log space (factors of any
    size); ``cw`` holds log Σ_{k in e} w_jk (−inf: none), ``c`` is scratch of B floats."""
    w, lacc = F.w, F.lacc
    N = w.shape[1]
    B = c.shape[0]
    out = ratio[j, i]
    top = -np.inf  # the common weights' largest log, for a sum without overflow
    for k in range(N):
        if w[j, k] > 0.0:
            top = max(top, -lacc[j, i, k])
    for e in range(B):
        c[e] = 0.0
    if top > -np.inf:
        # (most particles took no factor since the exchange: for them -lacc - top is -top exactly, so one exp
        # serves them all; and the others mostly took the same factors, a frame's look, so the last exp is kept)
        e0 = math.exp(-top)
        l_last, f_last = 0.0, e0
        for k in range(N):
            if w[j, k] > 0.0:
                lk = lacc[j, i, k]
                if lk == 0.0:
                    c[cell[k]] += w[j, k] * e0
                else:
                    if lk != l_last:
                        l_last = lk
                        f_last = math.exp(-lk - top)
                    c[cell[k]] += w[j, k] * f_last
    for e in range(B):
        if cw[e] > -np.inf and c[e] > 0.0:
            x = cw[e] - math.log(c[e]) - top
            out[e] = min(max(x, -LOG_RATIO_MAX), LOG_RATIO_MAX)
        elif cw[e] > -np.inf:
            out[e] = LOG_RATIO_MAX
        else:
            out[e] = 0.0


@numba.njit(cache=True, inline="always")
def _same_factors(lacc, j, h, i):  # pragma: no cover
    """Whether row j's links to team mates h and i hold the same log factor for every particle."""
    a, b = lacc[j, h], lacc[j, i]
    n = a.shape[0]
    for k0 in range(0, n, 512):  # (in blocks with no exit inside, so that the compiler may vectorise them)
        diff = False
        for k in range(k0, min(k0 + 512, n)):
            diff |= a[k] != b[k]
        if diff:
            return False
    return True


@numba.njit(cache=True)
def channel_row(i, pmf, ratio, delivered, fused, floor):  # pragma: no cover
    """Receiver i's fused pmf (module docstring) into ``fused[i]``: its own pmf ``pmf[i]`` (with the floor
    ``floor`` = ε π (B,)) times every heard team mate j's news ``exp(ratio[j, i])`` (:func:`channel_out`, computed
    at the sender). True if it heard anyone."""
    U, B = pmf.shape
    eps = 0.0
    for e in range(B):
        eps += floor[e]
    row = fused[i]  # (first Σ_j n_ji(e), in logs: 0 on a cell no heard team mate has news of)
    for e in range(B):
        row[e] = 0.0
    got = False
    for j in range(U):
        if j == i or not delivered[j, i]:
            continue
        got = True
        news = ratio[j, i]
        for e in range(B):
            row[e] += news[e]
    if not got:
        for e in range(B):
            row[e] = pmf[i, e]
        return False
    top = 0.0  # (the news' largest log: every exponent below is ≤ 0; p̃ ≤ 1 needs no shift)
    for e in range(B):
        if row[e] > top:
            top = row[e]
    e0 = math.exp(-top)
    tot = 0.0
    for e in range(B):
        q = (1.0 - eps) * pmf[i, e] + floor[e]
        row[e] = q * e0 if row[e] == 0.0 else q * math.exp(row[e] - top)
        tot += row[e]
    for e in range(B):
        row[e] /= tot
    return True


@numba.njit(cache=True)
def channel_after(i, F, delivered, w_before):  # pragma: no cover
    """Row i's log factors after its fusion: 0 for the team mates it heard (the fused belief is now what they
    share), plus the fusion's factor w_after / w_before for the others (with the relocated particles, whose mass
    is new to them)."""
    U = delivered.shape[0]
    w, lacc = F.w, F.lacc
    N = w.shape[1]
    for j in range(U):
        if j == i:
            continue
        if delivered[j, i]:
            for k in range(N):
                lacc[i, j, k] = 0.0
        else:
            for k in range(N):
                wb, wa = w_before[k], w[i, k]
                if wb > 0.0 and wa > 0.0:
                    lacc[i, j, k] += math.log(wa / wb)
                elif wa > 0.0:
                    lacc[i, j, k] = LOG_VANISHED


@numba.njit(cache=True, inline="always")
def channel_observed(i, k, F, log_ratio):  # pragma: no cover
    """Particle k of row i was inside its camera's footprint: its weight took the factor exp(``log_ratio``) =
    lk_in / lk_out relative to the particles outside; every link's log factor takes it too."""
    lacc = F.lacc
    for j in range(lacc.shape[1]):
        lacc[i, j, k] += log_ratio


@numba.njit(cache=True, inline="always")
def channel_reset(i, k, F):  # pragma: no cover
    """Particle k of row i re-appeared (the refresh) or the row restarted: it is common prior mass."""
    lacc = F.lacc
    for j in range(lacc.shape[1]):
        lacc[i, j, k] = 0.0

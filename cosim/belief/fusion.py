"""Optimal fusion of two edge pmfs under the squared Hellinger distance (paper §3.2).

``fuse(p, q)`` is r* of eq. 13 (eq. 27 per edge): the pmf that minimises
g(p, q, r) = H²(p, r) + H²(q, r) (eq. 10). It is a barycentre of the two beliefs, not a product of
evidence: it avoids double counting shared information but dilutes what one UAV saw alone.

The paper's agents exchange particle sets; eq. 27-28 only use the edge histogram E_w (eq. 6), so our
messages carry the sparse edge pmf (float32 non-zero bins) and the sender's pose, which is all the
receiver needs.
"""

from __future__ import annotations

import math

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source


def hellinger(p: np.ndarray, q: np.ndarray) -> float:
    """Hellinger distance H(p, q) of eq. 8 (in [0, 1])."""
    bc = float(np.sum(np.sqrt(np.asarray(p, float) * np.asarray(q, float))))
    return float(np.sqrt(max(0.0, 1.0 - bc)))


def hellinger2(p: np.ndarray, q: np.ndarray) -> float:
    """Squared Hellinger distance, eq. 9: 1 - Σ sqrt(p q)."""
    return max(0.0, 1.0 - float(np.sum(np.sqrt(np.asarray(p, float) * np.asarray(q, float)))))


def g_cost(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> float:
    """g(p, q, r) = H²(p, r) + H²(q, r), eq. 10-12."""
    return hellinger2(p, r) + hellinger2(q, r)


def fuse(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """r*(i) = (sqrt p(i) + sqrt q(i))² / (2 + 2 Σ_j sqrt(p(j) q(j))) — eq. 13 / eq. 27.

    Bins where both pmfs are zero stay zero; if both pmfs are all zero the result is all zero
    (the paper's convention).
    """
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    l = (np.sqrt(p) + np.sqrt(q)) ** 2
    total = l.sum()  # equals 2 + 2 Σ sqrt(pq) for normalised p, q (eq. 23 = eq. 13)
    if total <= 0:
        return np.zeros_like(l)
    return l / total


#: teams at least this large share one sum per inbox in ``hellinger_joint`` and ``geometric`` (smaller ones:
#: the plain per-receiver loops are faster; the two differ by rounding, so the threshold is part of a result)
SHARED_SUMS_MIN_UAVS = 8


@numba.njit(cache=True)
def fold_row(i, pmfs, sqrt_payload, delivered, out):  # pragma: no cover
    """Receiver i's sequential fold: eq. 27 with each message it got, in sender-id order, into ``out[i]``;
    True if it got any.

    Folded in square-root space: with s = √r, eq. 27 is s ← (s + √q) / √Z, Z = Σ_e (s_e + √q_e)², so a
    message costs one pass of additions and products (no square root or division per bin), and r = s² at
    the end. Z is summed as four partial sums in a fixed order (bins e mod 4, then (z0 + z1) + (z2 + z3)),
    without fast-math: the same result on every machine. Mathematically the fold of eq. 27 message by
    message; numerically it differs from squaring and normalising after each message by ~1e-15 relative.
    """
    U, E = pmfs.shape
    row = out[i]
    for e in range(E):
        row[e] = math.sqrt(pmfs[i, e])
    got = False
    for j in range(U):
        if not delivered[j, i]:
            continue
        got = True
        q = sqrt_payload[j]
        z0 = z1 = z2 = z3 = 0.0
        e = 0
        while e + 4 <= E:
            a0 = row[e] + q[e]
            a1 = row[e + 1] + q[e + 1]
            a2 = row[e + 2] + q[e + 2]
            a3 = row[e + 3] + q[e + 3]
            row[e] = a0
            row[e + 1] = a1
            row[e + 2] = a2
            row[e + 3] = a3
            z0 += a0 * a0
            z1 += a1 * a1
            z2 += a2 * a2
            z3 += a3 * a3
            e += 4
        while e < E:
            a0 = row[e] + q[e]
            row[e] = a0
            z0 += a0 * a0
            e += 1
        z = (z0 + z1) + (z2 + z3)
        f = 1.0 / math.sqrt(z) if z > 0 else 0.0
        for e in range(E):
            row[e] *= f
    for e in range(E):
        row[e] = row[e] * row[e] if got else pmfs[i, e]
    return got


@numba.njit(cache=True)
def joint_row(i, pmfs, sqrt_payload, delivered, out, acc):  # pragma: no cover
    """Receiver i's joint barycentre (:func:`fuse_all` of its own pmf and every message it got) into
    ``out[i]``, with ``acc (E,)`` as scratch; True if it got any (else ``out[i]`` is its own pmf)."""
    U, E = pmfs.shape
    got = False
    for e in range(E):
        out[i, e] = pmfs[i, e]
        acc[e] = math.sqrt(pmfs[i, e])
    for j in range(U):
        if not delivered[j, i]:
            continue
        got = True
        for e in range(E):
            acc[e] += sqrt_payload[j, e]
    if got:
        total = 0.0
        for e in range(E):
            out[i, e] = acc[e] * acc[e]
            total += out[i, e]
        for e in range(E):
            out[i, e] = out[i, e] / total if total > 0 else 0.0
    return got


@numba.njit(cache=True)
def _fuse_inboxes(pmfs, sqrt_payload, delivered, joint, out):  # pragma: no cover
    U, E = pmfs.shape
    got = np.zeros(U, dtype=np.bool_)
    acc = np.empty(E)
    for i in range(U):
        if joint:
            got[i] = joint_row(i, pmfs, sqrt_payload, delivered, out, acc)
        else:
            got[i] = fold_row(i, pmfs, sqrt_payload, delivered, out)
    return got


@numba.njit(cache=True)
def sqrt_senders(payload, delivered, out):  # pragma: no cover
    """``out[j] = √payload[j]`` (float64) for every sender j (a row of ``delivered`` with a delivery), zeros
    for the rest: once per sender and tick, as :func:`fuse_inboxes` does with numpy."""
    U, E = payload.shape
    for j in range(U):
        sent = False
        for i in range(U):
            if delivered[j, i]:
                sent = True
                break
        for e in range(E):
            out[j, e] = math.sqrt(np.float64(payload[j, e])) if sent else 0.0


def fuse_inboxes(pmfs: np.ndarray, payload: np.ndarray, delivered: np.ndarray,
                 joint: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Every receiver's fused pmf after a comms tick, in one compiled pass.

    ``pmfs (U, E)`` are the receivers' own pmfs, ``payload (U, E)`` the messages' pmfs (by sender),
    ``delivered[j, i]`` whether i got j's message. Sequential (default): receiver i folds eq. 27 over
    its messages in sender-id order (eq. 27 again and again); joint: :func:`fuse_all` of its own pmf
    and all its messages. Returns ``(fused (U, E), got (U,))``; rows of UAVs that got nothing are
    their own pmf.
    """
    pmfs = np.ascontiguousarray(pmfs, dtype=np.float64)
    out = np.empty_like(pmfs)
    senders = np.asarray(delivered).any(axis=1)
    sqrt_payload = np.zeros(pmfs.shape)
    sqrt_payload[senders] = np.sqrt(np.asarray(payload, dtype=np.float64)[senders])  # once per sender and tick
    delivered = np.ascontiguousarray(delivered, dtype=np.bool_)
    if not delivered.flags.writeable:  # a read-only view (Messages) would compile a second kernel signature
        delivered = delivered.copy()
    U = pmfs.shape[0]
    if joint and U >= SHARED_SUMS_MIN_UAVS:  # large teams: shared sums (small ones: the plain loop is faster)
        return _fuse_joint_grouped(pmfs, sqrt_payload, delivered, out)
    # (the engine's Hellinger rules run this and eq. 28 in one pass, rows in parallel threads:
    # ParticleBank.fuse_inboxes)
    got = _fuse_inboxes(pmfs, sqrt_payload, delivered, bool(joint), out)
    return out, got


def _fuse_joint_grouped(pmfs, sqrt_payload, delivered, out):
    """The joint rule in O(U·E) where receivers share an inbox: receivers whose *closed* inbox (the senders
    they heard, plus themselves) is the same set K — the whole team at full comms — share one sum
    S_K = Σ_{j∈K} √q_j, and receiver i's is S_K − √q_i + √p_i (√q_i = 0 when i sent nothing). The same
    pmf as summing its inbox one message at a time, up to floating-point rounding."""
    got = delivered.any(axis=0)
    out[:] = pmfs
    if not got.any():
        return out, got
    closed = delivered.copy()
    np.fill_diagonal(closed, True)
    groups: dict[bytes, list[int]] = {}
    for i in np.flatnonzero(got):
        groups.setdefault(closed[:, i].tobytes(), []).append(int(i))
    for members in groups.values():
        k = closed[:, members[0]]
        S = sqrt_payload[k].sum(axis=0)
        m = np.asarray(members)
        a = S[None, :] - sqrt_payload[m] + np.sqrt(pmfs[m])
        np.maximum(a, 0.0, out=a)  # (rounding can leave -0.0 where a bin is empty everywhere)
        a *= a
        tot = a.sum(axis=1, keepdims=True)
        out[m] = np.divide(a, tot, out=np.zeros_like(a), where=tot > 0)
    return out, got


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the fusion kernels on tiny inputs."""
    p = np.full((2, 2), 0.5)
    fuse_inboxes(p, p.astype(np.float32), np.array([[False, True], [True, False]]))
    fuse_inboxes(p, p.astype(np.float32), np.array([[False, True], [True, False]]), joint=True)


def fuse_all(pmfs) -> np.ndarray:
    """r ∝ (Σ_j sqrt p_j)²: the minimiser of Σ_j H²(p_j, r) over several pmfs at once.

    The same Lagrangian argument as Proposition 1 (eq. 14-23) with n pmfs instead of two; for two pmfs
    it is eq. 13. Unlike folding eq. 13 over the messages one by one (where the last one fused gets
    weight 1/2 and the receiver's own pmf 1/2^n in sqrt space), every pmf counts the same.
    """
    a = np.zeros_like(np.asarray(pmfs[0], dtype=float))
    for p in pmfs:
        a += np.sqrt(np.asarray(p, dtype=float))
    l = a * a
    total = l.sum()
    return l / total if total > 0 else np.zeros_like(l)


def disagreement(pmfs: np.ndarray) -> float:
    """Team disagreement Δ(k) = Σ_i Σ_j H²(E_i, E_j) of Proposition 3, for pmfs ``(U, E)``."""
    s = np.sqrt(np.clip(pmfs, 0.0, None))
    bc = s @ s.T
    return float(np.clip(1.0 - bc, 0.0, None).sum())


def entropy(pmfs: np.ndarray) -> np.ndarray:
    """Shannon entropy (nats) of each row of ``pmfs``."""
    p = np.clip(pmfs, 0.0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -np.where(p > 0, p * np.log(p), 0.0).sum(axis=-1)
    return h

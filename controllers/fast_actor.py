"""The trained actor's deterministic command as a compiled forward pass (inference fast path).

:class:`FastActor` copies an :class:`~controllers.model.Actor`'s weights into float32
arrays and computes :meth:`Actor.deterministic` (the Beta mean mapped onto the actuator
bounds, reflection symmetry included) row by row in a compiled (numba) kernel:

    x    = [vector[:15], onehot(phase), vector[16:]]                              (22,)
    e    = act(act(x W_e1 + b_e1) W_e2 + b_e2)                                 ego (H,)
    h_k  = act(act(n_k W_n1 + b_n1) W_n2 + b_n2)        each observed neighbour k (D,)
    per attention layer, heads of width d = D / heads:
      q = q_in W_q + b_q,  [k_k, v_k] = h_k W_kv + b_kv
      w = softmax over the observed k of (q . k_k) / sqrt(d)               (per head)
      msg = act((sum_k w_k v_k) W_o + b_o)  (0 without an observed neighbour)
      q_in = q_in + msg
    logits = act([e, msg] W_h1 + b_h1) W_h2 + b_h2                                  (4,)
    alpha, beta = 1 + softplus(logits + 0.5413),  x = alpha / (alpha + beta)

(for ``reflection_symmetric`` the logits are the mean over the observation and its
mirror image, ``0.5 (own + mirrored[[2, 1, 0, 3]])``, as in :meth:`Actor.logits`), then
:meth:`Actor.to_command` in torch's order of operations (numpy, over the batch). As in
the torch pass, the neighbours that are not observed take no part. ``tanh`` is the
rational minimax approximation of float32 libraries (odd degree-13 numerator, even
degree-6 denominator, argument clamped to +-7.9053; largest error 3.3e-7, 5.5 float32
ulps, against the exact tanh), so that the layer loops stay vectorised; the other
activations (relu, elu, silu, gelu) are the exact functions.

It agrees with the torch forward pass to float32 rounding, not to the last bit: the
unit-interval actions and the turn rates to 1e-6; the acceleration of the target-speed
actions, ``gain (target - speed)``, to 1e-6 times the speed range (the unit action's
1e-6 scaled to the range: 5.9e-5 m/s^2 for the shipped policies, measured 1.1e-5); a
test checks these.

Batch independence: a row's command is computed by the same sequence of float32
operations whatever the batch: each layer output ``y_j = b_j + x_0 W_0j + x_1 W_1j +
...`` summed in the order of the inputs (vectorised over the outputs j, never across
rows), nothing shared between rows. So a row's command does not depend on the other
rows of the batch, its place among them or the number of threads, bit for bit (a test
checks it), the episodes that :func:`layered_atm.rollout.run_episodes` flies in lockstep
stay what they are alone, and :class:`FastPolicy` passes only the active aircraft's
rows. From :data:`PARALLEL_ROWS` rows on, the rows are shared among ``threads`` threads
in :data:`PARALLEL_CHUNKS` chunks.

The rows go through each layer in blocks of :data:`BLOCK_ROWS`, four inputs per pass
over a layer's outputs: each row's operations and their order stay those above, so the
blocking changes no bit. Measured side by side on a 2-core AMD EPYC (random rows, 6
neighbours, about half observed), this is 4.8-5.4 times as fast as the torch forward
pass under ``torch.inference_mode`` on 40 rows and 2.2-2.5 times on 1,000-10,000 rows
(one and two threads each); unlike that pass, whose matrix products leave a row's
rounding to the math library and the shape of the batch, its rows do not depend on the
batch.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numba
import numpy as np
from numba import njit, prange

from controllers.model import Actor
from layered_atm import kernel_cache
from layered_atm.observations import (
    MIRROR_SIGN,
    NEIGHBOR_MIRROR_SIGN,
    OBS,
    V_REF_MPS,
    Observation,
)
from layered_atm.validation import ConfigError

kernel_cache.configure()

PARALLEL_ROWS = 256
"""Rows from which a batch is shared among threads."""
PARALLEL_CHUNKS = 32
"""Chunks of rows a shared batch is cut into (each chunk's rows on one thread)."""
BLOCK_ROWS = 8
"""Rows that go through each layer together (they share its weights while cached)."""
ACTIVATIONS = ("tanh", "relu", "elu", "silu", "gelu")
OBS_PHASE = OBS.phase
MIRROR32 = np.asarray(MIRROR_SIGN, dtype=np.float32)
NMIRROR32 = np.asarray(NEIGHBOR_MIRROR_SIGN, dtype=np.float32)
_BETA_SHIFT = np.float32(0.5413)  # softplus(0.5413) = 1 (Actor.dist)
_F0, _F1, _HALF = np.float32(0.0), np.float32(1.0), np.float32(0.5)
_INV_SQRT2 = np.float32(1.0 / math.sqrt(2.0))
# tanh(x) ~ x P(x^2) / Q(x^2), |x| clamped (module docstring)
_TANH_CLAMP = np.float32(7.90531110763549805)
_A13, _A11, _A9 = (
    np.float32(-2.76076847742355e-16),
    np.float32(2.00018790482477e-13),
    np.float32(-8.60467152213735e-11),
)
_A7, _A5, _A3 = (
    np.float32(5.12229709037114e-08),
    np.float32(1.48572235717979e-05),
    np.float32(6.37261928875436e-04),
)
_A1 = np.float32(4.89352455891786e-03)
_B6, _B4 = np.float32(1.19825839466702e-06), np.float32(1.18534705686654e-04)
_B2, _B0 = np.float32(2.26843463243900e-03), np.float32(4.89352518554385e-03)


@njit(inline="always", error_model="numpy")
def tanh32(x):  # pragma: no cover - compiled
    """tanh of a float32 by the rational approximation of the module docstring."""
    x = min(max(x, -_TANH_CLAMP), _TANH_CLAMP)
    x2 = x * x
    p = x2 * _A13 + _A11
    p = x2 * p + _A9
    p = x2 * p + _A7
    p = x2 * p + _A5
    p = x2 * p + _A3
    p = x2 * p + _A1
    q = x2 * _B6 + _B4
    q = x2 * q + _B2
    q = x2 * q + _B0
    return x * p / q


@njit(error_model="numpy")
def _activate(y, n, kind):  # pragma: no cover - compiled
    """``y[:n] = act(y[:n])``, ``kind`` an index of :data:`ACTIVATIONS`."""
    if kind == 0:
        for j in range(n):
            y[j] = tanh32(y[j])
    elif kind == 1:
        for j in range(n):
            y[j] = max(y[j], _F0)
    elif kind == 2:
        for j in range(n):
            v = y[j]
            y[j] = v if v > _F0 else np.float32(math.expm1(v))
    elif kind == 3:
        for j in range(n):
            v = y[j]
            y[j] = v / (_F1 + np.float32(math.exp(-v)))
    else:
        for j in range(n):
            v = y[j]
            y[j] = _HALF * v * (_F1 + np.float32(math.erf(v * _INV_SQRT2)))


@njit(error_model="numpy")
def _dense_rows(x, n, w, b, y):  # pragma: no cover - compiled
    """``y[r] = x[r] w + b`` (``x (R, in)``, ``w (in, out)``, ``b (out,)``) for the rows
    ``r < n`` of a block, each row's products added in the order of its inputs (module
    docstring, "Batch independence"): ``y_rj = (((b_j + x_r0 w_0j) + x_r1 w_1j) + ...)``,
    vectorised over the outputs ``j``; four inputs per pass over ``y`` and the block's
    rows sharing each weight row while it is cached change neither the operations nor
    their order."""
    n_out, n_in = b.shape[0], w.shape[0]
    for r in range(n):
        for j in range(n_out):
            y[r, j] = b[j]
    i = 0
    while i + 4 <= n_in:  # four inputs per pass over y: the same additions, in order
        for r in range(n):
            x0, x1, x2, x3 = x[r, i], x[r, i + 1], x[r, i + 2], x[r, i + 3]
            for j in range(n_out):
                acc = y[r, j] + x0 * w[i, j]
                acc = acc + x1 * w[i + 1, j]
                acc = acc + x2 * w[i + 2, j]
                y[r, j] = acc + x3 * w[i + 3, j]
        i += 4
    while i < n_in:
        for r in range(n):
            xi = x[r, i]
            for j in range(n_out):
                y[r, j] += xi * w[i, j]
        i += 1


@njit(error_model="numpy")
def _activate_rows(y, n, m, kind):  # pragma: no cover - compiled
    """``y[r, :m] = act(y[r, :m])`` for the rows ``r < n``."""
    for r in range(n):
        _activate(y[r], m, kind)


@njit(error_model="numpy")
def _block_logits(lo, n, vec, nb, mk, sign, nsign, wts, kind, heads, buf, out):  # pragma: no cover
    """Pre-softplus Beta parameters ``out[r] (4,)`` of the observation rows ``lo + r``, ``r
    < n`` (a block of at most ``BLOCK_ROWS``): ``vec (B, 20)``, ``nb (B, K, 5)``, ``mk (B,
    K)``, the features multiplied by ``sign`` / ``nsign`` (the mirror image, or ones);
    ``wts`` the weights (:meth:`FastActor.__init__`), ``buf`` scratch. Each row goes
    through the module docstring's layers alone; the block only shares the weights."""
    we1, be1, we2, be2, wn1, bn1, wn2, bn2, wq, bq, wkv, bkv, wo, bo, wh1, bh1, wh2, bh2 = wts
    x, a, e, nx, na, h, kv, qin, q, m, t, msg, cat, z, s, first, count = buf
    K = mk.shape[1]
    H = be2.shape[0]
    D = bn2.shape[0]
    for r in range(n):
        v = vec[lo + r]
        phase = v[OBS_PHASE] * sign[OBS_PHASE]
        for i in range(OBS_PHASE):
            x[r, i] = v[i] * sign[i]
        x[r, OBS_PHASE] = _F1 if phase == _F1 else _F0
        x[r, OBS_PHASE + 1] = _F1 if phase == np.float32(2.0) else _F0
        x[r, OBS_PHASE + 2] = _F1 if phase == np.float32(3.0) else _F0
        for i in range(OBS_PHASE + 1, v.shape[0]):
            x[r, i + 2] = v[i] * sign[i]
    _dense_rows(x, n, we1, be1, a)
    _activate_rows(a, n, be1.shape[0], kind)
    _dense_rows(a, n, we2, be2, e)
    _activate_rows(e, n, H, kind)
    for r in range(n):
        for j in range(H):
            msg[r, j] = _F0
    layers = bq.shape[0]
    total = 0  # observed neighbours of the block, packed row after row
    if layers > 0:
        for r in range(n):
            first[r] = total
            for k in range(K):
                if mk[lo + r, k]:
                    for i in range(nb.shape[2]):
                        nx[total, i] = nb[lo + r, k, i] * nsign[i]
                    total += 1
            count[r] = total - first[r]
    if total > 0:
        _dense_rows(nx, total, wn1, bn1, na)
        _activate_rows(na, total, bn1.shape[0], kind)
        _dense_rows(na, total, wn2, bn2, h)
        _activate_rows(h, total, D, kind)
        d = D // heads
        scale = np.float32(1.0 / math.sqrt(d))
        for r in range(n):
            for j in range(H):
                qin[r, j] = e[r, j]
        for layer in range(layers):
            _dense_rows(qin, n, wq[layer], bq[layer], q)
            _dense_rows(h, total, wkv[layer], bkv[layer], kv)
            for r in range(n):
                M, k0 = count[r], first[r]
                if M == 0:
                    for j in range(D):
                        m[r, j] = _F0
                    continue
                for hd in range(heads):
                    top = -np.inf
                    for k in range(M):
                        dot = _F0
                        for u in range(hd * d, (hd + 1) * d):
                            dot += q[r, u] * kv[k0 + k, u]
                        s[k] = dot * scale
                        top = max(top, s[k])
                    norm = _F0
                    for k in range(M):
                        s[k] = np.float32(math.exp(s[k] - top))
                        norm += s[k]
                    for k in range(M):
                        s[k] = s[k] / norm
                    for u in range(hd * d, (hd + 1) * d):
                        acc = _F0
                        for k in range(M):
                            acc += s[k] * kv[k0 + k, D + u]
                        m[r, u] = acc
            _dense_rows(m, n, wo[layer], bo[layer], t)
            for r in range(n):
                if count[r] == 0:
                    continue  # no observed neighbour: msg stays 0
                _activate(t[r], H, kind)
                for j in range(H):
                    msg[r, j] = t[r, j]
                    qin[r, j] = qin[r, j] + t[r, j]
    for r in range(n):
        for j in range(H):
            cat[r, j] = e[r, j]
            cat[r, H + j] = msg[r, j]
    _dense_rows(cat, n, wh1, bh1, z)
    _activate_rows(z, n, bh1.shape[0], kind)
    _dense_rows(z, n, wh2, bh2, out)


@njit(error_model="numpy")
def _beta_rows(lo, hi, vec, nb, mk, wts, kind, heads, mirror, ab):  # pragma: no cover
    """The Beta parameters ``ab[r] = (alpha_0, alpha_1, beta_0, beta_1)`` of the rows ``lo
    <= r < hi`` (module docstring), in blocks of ``BLOCK_ROWS`` rows."""
    we1, be1, we2, be2, wn1, bn1, wn2, bn2, wq, bq, wkv, bkv, wo, bo, wh1, bh1, wh2, bh2 = wts
    R = BLOCK_ROWS
    H, K, D = be2.shape[0], mk.shape[1], bn2.shape[0]
    buf = (
        np.empty((R, we1.shape[0]), np.float32),  # x
        np.empty((R, be1.shape[0]), np.float32),  # a: the ego encoder's first layer
        np.empty((R, H), np.float32),  # e
        np.empty((R * K, nb.shape[2]), np.float32),  # nx: observed neighbours' features
        np.empty((R * K, bn1.shape[0]), np.float32),  # na: their first layer
        np.empty((R * K, D), np.float32),  # h
        np.empty((R * K, 2 * D), np.float32),  # kv
        np.empty((R, H), np.float32),  # qin
        np.empty((R, D), np.float32),  # q
        np.empty((R, D), np.float32),  # m
        np.empty((R, H), np.float32),  # t: the output projection
        np.empty((R, H), np.float32),  # msg
        np.empty((R, 2 * H), np.float32),  # cat
        np.empty((R, bh1.shape[0]), np.float32),  # z
        np.empty(K, np.float32),  # s
        np.empty(R, np.int64),  # first observed neighbour of each row in nx
        np.empty(R, np.int64),  # count of them
    )
    ones = np.ones(vec.shape[1], np.float32)
    ones_n = np.ones(nb.shape[2], np.float32)
    own = np.empty((R, 4), np.float32)
    mir = np.empty((R, 4), np.float32)
    for b0 in range(lo, hi, R):
        n = min(R, hi - b0)
        _block_logits(b0, n, vec, nb, mk, ones, ones_n, wts, kind, heads, buf, own)
        if mirror:
            _block_logits(b0, n, vec, nb, mk, MIRROR32, NMIRROR32, wts, kind, heads, buf, mir)
            for r in range(n):
                own[r, 0], own[r, 1], own[r, 2], own[r, 3] = (
                    _HALF * (own[r, 0] + mir[r, 2]),
                    _HALF * (own[r, 1] + mir[r, 1]),
                    _HALF * (own[r, 2] + mir[r, 0]),
                    _HALF * (own[r, 3] + mir[r, 3]),
                )
        for r in range(n):
            for j in range(4):
                x = own[r, j] + _BETA_SHIFT
                ab[b0 + r, j] = _F1 + (max(x, _F0) + np.float32(math.log1p(math.exp(-abs(x)))))


@njit(cache=True, error_model="numpy")
def _beta_serial(vec, nb, mk, wts, kind, heads, mirror):  # pragma: no cover - compiled
    ab = np.empty((vec.shape[0], 4), np.float32)
    _beta_rows(0, vec.shape[0], vec, nb, mk, wts, kind, heads, mirror, ab)
    return ab


@njit(cache=True, parallel=True, error_model="numpy")
def _beta_parallel(vec, nb, mk, wts, kind, heads, mirror):  # pragma: no cover - compiled
    B = vec.shape[0]
    ab = np.empty((B, 4), np.float32)
    for c in prange(PARALLEL_CHUNKS):
        _beta_rows(
            c * B // PARALLEL_CHUNKS,
            (c + 1) * B // PARALLEL_CHUNKS,
            vec, nb, mk, wts, kind, heads, mirror, ab,
        )  # fmt: skip
    return ab


class FastActor:
    """The compiled forward pass of ``actor`` (module docstring); a snapshot of its
    weights. ``threads``: for batches of :data:`PARALLEL_ROWS` rows or more (default: 2,
    or 1 on a one-core machine; at most numba's thread count)."""

    def __init__(self, actor: Actor, threads: int | None = None) -> None:
        self.threads = min(2, os.cpu_count() or 1) if threads is None else threads
        mc = actor.mc
        self.mc = mc
        if mc.activation not in ACTIVATIONS:
            raise ConfigError(
                f"model.activation={mc.activation!r} has no compiled fast path; "
                f"choose from {list(ACTIVATIONS)}"
            )
        self.kind = ACTIVATIONS.index(mc.activation)

        def lin(layer: Any) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN401 - nn.Linear
            w = layer.weight.detach().cpu().numpy().astype(np.float32)
            b = layer.bias.detach().cpu().numpy().astype(np.float32)
            return np.ascontiguousarray(w.T), np.ascontiguousarray(b)

        enc = actor.encoder
        D = enc.nbr[2].out_features
        H = enc.ego[2].out_features
        attn = [(lin(lay["q"]), lin(lay["kv"]), lin(lay["o"])) for lay in enc.layers]

        def stack(i: int, j: int, shape: tuple[int, ...]) -> np.ndarray:
            if not attn:
                return np.zeros((0, *shape), dtype=np.float32)
            return np.ascontiguousarray(np.stack([a[i][j] for a in attn]))

        self.weights = (
            *lin(enc.ego[0]),
            *lin(enc.ego[2]),
            *lin(enc.nbr[0]),
            *lin(enc.nbr[2]),
            stack(0, 0, (H, D)),
            stack(0, 1, (D,)),
            stack(1, 0, (D, 2 * D)),
            stack(1, 1, (2 * D,)),
            stack(2, 0, (D, H)),
            stack(2, 1, (H,)),
            *lin(actor.head[0][0]),
            *lin(actor.head[1]),
        )
        self.heads = mc.attn_heads
        self.low = np.asarray(mc.action_low, dtype=np.float32)
        self.high = np.asarray(mc.action_high, dtype=np.float32)
        # the clip of aircraft_commands, in float64 as the simulator takes commands
        self.bounds = tuple(
            np.asarray(b, dtype=np.float64) for b in (mc.action_low, mc.action_high)
        )

    def beta_parameters(
        self, vector: np.ndarray, neighbors: np.ndarray, mask: np.ndarray
    ) -> np.ndarray:
        """The Beta parameters ``(B, 4)`` float32, ``(alpha_0, alpha_1, beta_0, beta_1)``
        of :meth:`Actor.dist`, of the rows ``vector (B, 20)``, ``neighbors (B, K, 5)``,
        ``mask (B, K)``."""
        vec = np.ascontiguousarray(vector, dtype=np.float32)
        nb = np.ascontiguousarray(neighbors, dtype=np.float32)
        mk = np.ascontiguousarray(mask, dtype=np.bool_)
        args = (vec, nb, mk, self.weights, self.kind, self.heads, self.mc.reflection_symmetric)
        threads = min(self.threads, numba.config.NUMBA_NUM_THREADS)
        if threads < 2 or vec.shape[0] < PARALLEL_ROWS:
            return _beta_serial(*args)
        before = numba.get_num_threads()
        numba.set_num_threads(threads)
        try:
            return _beta_parallel(*args)
        finally:
            numba.set_num_threads(before)

    def unit_action(
        self, vector: np.ndarray, neighbors: np.ndarray, mask: np.ndarray
    ) -> np.ndarray:
        """The Beta mean ``(B, 2)`` float32 in [0, 1], ``alpha / (alpha + beta)``
        (:meth:`Actor.dist`), of the rows ``vector (B, 20)``, ``neighbors (B, K, 5)``,
        ``mask (B, K)``."""
        ab = self.beta_parameters(vector, neighbors, mask)
        return ab[:, :2] / (ab[:, :2] + ab[:, 2:])

    def command(
        self,
        vector: np.ndarray,
        neighbors: np.ndarray,
        mask: np.ndarray,
        turn_envelope: np.ndarray,
    ) -> np.ndarray:
        """The deterministic SI command ``(B, 2)`` (rad/s, m/s^2, float32) of the rows
        ``vector (B, 20)``, ``neighbors (B, K, 5)``, ``mask (B, K)`` and turn envelope
        ``turn_envelope (B,)`` (m/s): :meth:`Actor.deterministic`."""
        x = self.unit_action(vector, neighbors, mask)
        vec = np.asarray(vector, dtype=np.float32)
        return self._to_command(x, vec, np.asarray(turn_envelope, dtype=np.float32))

    def aircraft_commands(
        self,
        vector: np.ndarray,
        neighbors: np.ndarray,
        mask: np.ndarray,
        active: np.ndarray,
        turn_envelope: np.ndarray,
    ) -> np.ndarray:
        """Commands ``(..., 2)`` float64 (rad/s, m/s^2) of aircraft indexed ``(...)``
        (episodes x aircraft): observation arrays ``vector (..., 20)``, ``neighbors (...,
        K, 5)``, ``mask (..., K)``, ``active (...)``, ``turn_envelope (...)`` m/s. Only the
        active aircraft's rows go through the network; their :meth:`command` is clipped
        to the actuator bounds, the inactive aircraft's commands are zero."""
        vec = np.asarray(vector, dtype=np.float32)
        shape = vec.shape[:-1]
        rows = np.flatnonzero(np.asarray(active).reshape(-1))
        nb = np.asarray(neighbors, dtype=np.float32)
        mk = np.asarray(mask, dtype=bool)
        env = np.asarray(turn_envelope, dtype=np.float32).reshape(-1)
        cmd = np.zeros((math.prod(shape), 2))
        if rows.size:
            flat = (
                vec.reshape(-1, vec.shape[-1]),
                nb.reshape(-1, *nb.shape[-2:]),
                mk.reshape(-1, mk.shape[-1]),
                env,
            )
            if rows.size < cmd.shape[0]:  # all active: no copy
                flat = tuple(a[rows] for a in flat)
            cmd[rows] = np.clip(self.command(*flat).astype(np.float64), *self.bounds)
        return cmd.reshape(*shape, 2)

    def _to_command(self, x: np.ndarray, vec: np.ndarray, env: np.ndarray) -> np.ndarray:
        """:meth:`Actor.to_command` in float32, in torch's order of operations."""
        mc = self.mc
        cmd = self.low + x * (self.high - self.low)
        if mc.speed_action == "acceleration":
            return cmd
        v_lo = np.float32(mc.speed_range[0])
        if mc.speed_action == "envelope":
            top = np.clip(np.float32(mc.envelope_margin) * env, v_lo, np.float32(mc.speed_range[1]))
            span = top - v_lo
        else:  # torch subtracts the two Python floats first
            span = np.float32(mc.speed_range[1] - mc.speed_range[0])
        target = v_lo + x[..., 1] * span
        speed = vec[..., OBS.speed] * np.float32(V_REF_MPS)
        accel = np.float32(mc.speed_gain) * (target - speed)
        cmd[..., 1] = np.clip(accel, self.low[1], self.high[1])
        return cmd


class FastPolicy:
    """A :class:`~controllers.policy.MARLPolicy` flown deterministically through
    :class:`FastActor`: :meth:`act` maps an observation of ``E`` episodes x ``N``
    aircraft to commands ``(E, N, 2)`` float64 (rad/s, m/s^2), clipped to the actuator
    bounds, zero for inactive aircraft, as ``MARLPolicy.act`` does. A row's command does
    not depend on the batch (module docstring), so no row padding is needed."""

    def __init__(self, policy: Any) -> None:  # noqa: ANN401 - a MARLPolicy
        self.actor = FastActor(policy.actor)

    def act(self, obs: Observation) -> np.ndarray:
        """Commands ``(E, N, 2)``: turn rate (rad/s), acceleration (m/s^2); only the
        active aircraft's rows go through the network."""
        return self.actor.aircraft_commands(
            obs.vector, obs.neighbors, obs.neighbor_mask, obs.active, obs.turn_envelope_mps
        )

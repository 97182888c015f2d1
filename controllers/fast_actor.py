"""The trained actor's deterministic command as a numpy forward pass (inference fast path).

:class:`FastActor` copies an :class:`~controllers.model.Actor`'s weights into numpy
float32 arrays and computes :meth:`Actor.deterministic` (the Beta mean mapped onto the
actuator bounds, reflection symmetry included) with a fixed sequence of numpy calls:

    x      = [vector[:15], onehot(phase), vector[16:]]                       (B, 22)
    e      = act(act(x W_e1 + b_e1) W_e2 + b_e2)                             ego (B, H)
    h      = act(act(n W_n1 + b_n1) W_n2 + b_n2)                    neighbours (B, K, D)
    per attention layer, heads of width d = D / heads:
      q = q_in W_q + b_q,  [k, v] = h W_kv + b_kv
      w = softmax_K(q . k / sqrt(d) - 1e9 [not observed])
      msg = act((w v) W_o + b_o) [any neighbour],  q_in = q_in + msg
    logits = act([e, msg] W_h1 + b_h1) W_h2 + b_h2                             (B, 4)
    alpha, beta = 1 + softplus(logits + 0.5413),  x = alpha / (alpha + beta)

(for ``reflection_symmetric`` the logits are the mean over the observation and its
mirror image, as in :meth:`Actor.logits`; the mirror images are further blocks, or for
at most ``ROWS / 2`` rows further rows of the same block), then
:meth:`Actor.to_command` in torch's order of operations. It agrees with the torch
forward pass to float32 rounding, not to the last bit: the unit-interval actions and the
turn rates to 1e-6; the acceleration of the target-speed actions, ``gain (target -
speed)``, to 1e-6 times the speed range (the unit action's 1e-6 scaled to 60 m/s; 1e-5
m/s^2 for the shipped policies, whose target and speed, 30-90 m/s, carry a float32
rounding of 4-8e-6 m/s); a test checks these.

Batch independence: the rows are computed in blocks of :data:`ROWS` (the batch padded
with zero rows), every matrix product as a stack of ``ROWS``-row products of one shape,
every other operation elementwise or along a row. The layers' products run in float64
(float32 inputs and weights, rounded to float32 after the bias): some processors' float32
matrix kernels round a row differently by its place in the block, their float64 kernels
do not. A row's command then does not depend on
the other rows of the batch or its place among them (a test checks it), so the episodes
that :func:`layered_atm.rollout.run_episodes` flies in lockstep stay what they are alone,
and :class:`FastPolicy` passes only the active aircraft's rows (at 40 aircraft, up to 32
of them and their mirror images fill one block: half the work of two).

Large batches pass through the network :data:`CHUNK` blocks at a time, so that the
intermediate arrays stay in the processor's cache (at 10,000 aircraft this halves the
time of one pass over the whole batch); from :data:`THREADED_CHUNKS` chunks on the
chunks are shared among ``threads`` threads (numpy releases the interpreter lock in its
products), each writing its own rows: the same numbers.

Without torch's per-operation dispatch this is 5-20x faster than the torch forward pass
on small batches (40 aircraft) and about as fast on large ones.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import torch

from controllers.model import Actor
from layered_atm.observations import (
    MIRROR_SIGN,
    NEIGHBOR_MIRROR_SIGN,
    OBS,
    V_REF_MPS,
    Observation,
)

ROWS = 64  # rows per block
CHUNK = 8  # blocks per pass through the network
THREADED_CHUNKS = 4  # chunks from which they are shared among threads
_BETA_SHIFT = np.float32(0.5413)  # softplus(0.5413) = 1 (Actor.dist)


def _activation(name: str):  # noqa: ANN202 - an elementwise numpy function
    """The activation as a numpy function of a fresh array (tanh and relu in place)."""
    if name == "tanh":
        return lambda x: np.tanh(x, out=x)
    if name == "relu":
        return lambda x: np.maximum(x, np.float32(0.0), out=x)
    if name == "elu":
        return lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, np.float32(0.0))))
    if name == "silu":
        return lambda x: x / (np.float32(1.0) + np.exp(-x))
    # gelu (exact, as torch's default): x Phi(x)
    from scipy.special import erf

    return lambda x: (0.5 * x * (1.0 + erf(x / math.sqrt(2.0)))).astype(np.float32)


def _softplus(x: np.ndarray) -> np.ndarray:
    """log(1 + e^x), computed stably."""
    return np.maximum(x, np.float32(0.0)) + np.log1p(np.exp(-np.abs(x)))


def _blocks(a: np.ndarray, dtype: type) -> np.ndarray:
    """``a (B, ...)`` as ``(blocks, ROWS, ...)`` of ``dtype``, padded with zero rows."""
    B = a.shape[0]
    out = np.zeros((-(-B // ROWS) * ROWS, *a.shape[1:]), dtype=dtype)
    out[:B] = a
    return out.reshape(-1, ROWS, *a.shape[1:])


class FastActor:
    """The numpy forward pass of ``actor`` (module docstring); a snapshot of its weights.
    ``threads``: for large batches (default: 2, or 1 on a one-core machine)."""

    def __init__(self, actor: Actor, threads: int | None = None) -> None:
        self.threads = min(2, os.cpu_count() or 1) if threads is None else threads
        self._pool: ThreadPoolExecutor | None = None
        mc = actor.mc
        self.mc = mc
        self.act = _activation(mc.activation)

        def lin(layer: torch.nn.Linear) -> tuple[np.ndarray, np.ndarray]:
            # float32 weights held as float64: the products run in double precision
            w = layer.weight.detach().cpu().numpy().astype(np.float32).T.astype(np.float64)
            return w, layer.bias.detach().cpu().numpy().astype(np.float32).astype(np.float64)

        enc = actor.encoder
        self.ego = [lin(enc.ego[0]), lin(enc.ego[2])]
        self.nbr = [lin(enc.nbr[0]), lin(enc.nbr[2])]
        self.attn = [(lin(lay["q"]), lin(lay["kv"]), lin(lay["o"])) for lay in enc.layers]
        self.heads = mc.attn_heads
        self.head = [lin(actor.head[0][0]), lin(actor.head[1])]
        self.low = np.asarray(mc.action_low, dtype=np.float32)
        self.high = np.asarray(mc.action_high, dtype=np.float32)
        # the clip of aircraft_commands, in float64 as the simulator takes commands
        self.bounds = tuple(
            np.asarray(b, dtype=np.float64) for b in (mc.action_low, mc.action_high)
        )

    def __getstate__(self) -> dict[str, Any]:
        """Picklable (for process pools): the thread pool is not copied, a new one starts
        when needed."""
        state = self.__dict__.copy()
        state["_pool"] = None
        state.pop("act", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.act = _activation(self.mc.activation)

    def _linear(self, x: np.ndarray, wb: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """``x (blocks, ROWS, ..., in) W + b`` as a stack of fixed-shape products, in float64
        and rounded to float32 (module docstring, "Batch independence")."""
        w, b = wb
        y = np.matmul(x, w)
        y += b
        return y.astype(np.float32)

    def _logits(self, vec: np.ndarray, nb: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Pre-softplus Beta parameters ``(blocks, ROWS, 4)`` of :meth:`Actor.logits`
        without the reflection average; inputs ``(blocks, ROWS, ...)``."""
        act = self.act
        phase = vec[..., OBS.phase : OBS.phase + 1]
        x = np.concatenate(
            [
                vec[..., : OBS.phase],
                (phase == 1).astype(np.float32),
                (phase == 2).astype(np.float32),
                (phase == 3).astype(np.float32),
                vec[..., OBS.phase + 1 :],
            ],
            -1,
        )
        e = act(self._linear(act(self._linear(x, self.ego[0])), self.ego[1]))
        msg = np.zeros_like(e)
        if self.attn:
            G, R, K, _ = nb.shape
            flat = nb.reshape(G, R * K, -1)  # neighbours as rows of one product per block
            h = act(self._linear(act(self._linear(flat, self.nbr[0])), self.nbr[1]))
            D = h.shape[-1]
            H, d = self.heads, D // self.heads
            bias = np.where(mask, np.float32(0.0), np.float32(-1e9))[:, :, None, :]
            any_n = mask.any(-1, keepdims=True)
            q_in = e
            scale = np.float32(1.0 / math.sqrt(d))
            for wq, wkv, wo in self.attn:
                q = self._linear(q_in, wq).reshape(G, R, H, 1, d)
                kv = self._linear(h, wkv).reshape(G, R, K, 2, H, d)
                k = kv[..., 0, :, :].transpose(0, 1, 3, 4, 2)  # (G, R, H, d, K)
                v = kv[..., 1, :, :].transpose(0, 1, 3, 2, 4)  # (G, R, H, K, d)
                s = (q @ k)[..., 0, :] * scale + bias  # (G, R, H, K)
                s = np.exp(s - s.max(-1, keepdims=True))
                w = s / s.sum(-1, keepdims=True)
                m = (w[..., None, :] @ v).reshape(G, R, D)
                msg = act(self._linear(m, wo)) * any_n
                q_in = q_in + msg
        z = act(self._linear(np.concatenate([e, msg], -1), self.head[0]))
        return self._linear(z, self.head[1])

    def unit_action(
        self, vector: np.ndarray, neighbors: np.ndarray, mask: np.ndarray
    ) -> np.ndarray:
        """The Beta mean ``(B, 2)`` in [0, 1] (:meth:`Actor.dist`) of the rows ``vector (B,
        20)``, ``neighbors (B, K, 5)``, ``mask (B, K)``."""
        B = vector.shape[0]
        return self._unit(vector, neighbors, mask).reshape(-1, 2)[:B]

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
        B = vector.shape[0]
        x = self._unit(vector, neighbors, mask)
        vec, env = _blocks(vector, np.float32), _blocks(turn_envelope, np.float32)
        return self._to_command(x, vec, env).reshape(-1, 2)[:B]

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

    def _unit(self, vector: np.ndarray, neighbors: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The Beta mean ``(blocks, ROWS, 2)`` of the rows padded to whole blocks, computed
        :data:`CHUNK` blocks at a time (so that the intermediate arrays stay in cache)."""
        B = vector.shape[0]
        if self.mc.reflection_symmetric and 2 * B <= ROWS:
            return self._unit_packed(vector, neighbors, mask)
        vec = _blocks(vector, np.float32)
        nb = _blocks(neighbors, np.float32)
        mk = _blocks(mask, bool)
        G = vec.shape[0]
        if G <= CHUNK:
            return self._unit_blocks(vec, nb, mk)
        out = np.empty((G, ROWS, 2), dtype=np.float32)

        def chunk(a: int) -> None:
            out[a : a + CHUNK] = self._unit_blocks(
                vec[a : a + CHUNK], nb[a : a + CHUNK], mk[a : a + CHUNK]
            )

        starts = range(0, G, CHUNK)
        if self.threads > 1 and G >= THREADED_CHUNKS * CHUNK:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="fast-actor")
            list(self._pool.map(chunk, starts))
        else:
            for a in starts:
                chunk(a)
        return out

    def _unit_packed(
        self, vector: np.ndarray, neighbors: np.ndarray, mask: np.ndarray
    ) -> np.ndarray:
        """:meth:`_unit` of at most ``ROWS / 2`` rows with reflection symmetry: the rows and
        their mirror images in one block (half the work of two)."""
        B = vector.shape[0]
        vec = np.asarray(vector, dtype=np.float32)
        nb = np.asarray(neighbors, dtype=np.float32)
        both = self._logits(
            _blocks(np.concatenate([vec, vec * MIRROR_SIGN]), np.float32),
            _blocks(np.concatenate([nb, nb * NEIGHBOR_MIRROR_SIGN]), np.float32),
            _blocks(np.concatenate([mask, mask]), bool),
        )[0]
        out = np.zeros((1, ROWS, 4), dtype=np.float32)
        out[0, :B] = np.float32(0.5) * (both[:B] + both[B : 2 * B][:, [2, 1, 0, 3]])
        ab = np.float32(1.0) + _softplus(out + _BETA_SHIFT)
        return ab[..., :2] / (ab[..., :2] + ab[..., 2:])

    def _unit_blocks(self, vec: np.ndarray, nb: np.ndarray, mk: np.ndarray) -> np.ndarray:
        """:meth:`_unit` of whole blocks ``(blocks, ROWS, ...)``."""
        if self.mc.reflection_symmetric:  # the mirror images as further blocks
            G = vec.shape[0]
            both = self._logits(
                np.concatenate([vec, vec * MIRROR_SIGN]),
                np.concatenate([nb, nb * NEIGHBOR_MIRROR_SIGN]),
                np.concatenate([mk, mk]),
            )
            own, mirrored = both[:G], both[G:]
            out = np.float32(0.5) * (own + mirrored[..., [2, 1, 0, 3]])
        else:
            out = self._logits(vec, nb, mk)
        ab = np.float32(1.0) + _softplus(out + _BETA_SHIFT)
        return ab[..., :2] / (ab[..., :2] + ab[..., 2:])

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

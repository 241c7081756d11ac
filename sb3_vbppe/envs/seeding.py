"""
``np.random.default_rng(seed).uniform(low, high)`` for many seeds at once, bit for bit.

gymnasium seeds an env's ``reset(seed=s)`` with ``np.random.Generator(PCG64(SeedSequence(s)))``; building one
generator per seed is most of the cost of a short episode's reset on a Ray worker of numpy pendulums.
:func:`seeded_uniform` computes the same first draws for a vector of seeds with numpy integer arithmetic: numpy's
``SeedSequence`` hashing (pool of 4 32-bit words, ``generate_state(4, uint64)``), PCG64's seeding
(``pcg_setseq_128_srandom_r``) and its XSL-RR output, then ``next_double`` and ``low + (high - low) * u`` as numpy's
``random_uniform`` does. 128-bit products are assembled from 32-bit halves. ``tests/test_envs.py`` checks it against
``np.random.default_rng`` for thousands of seeds.

Only non-negative seeds below ``2**32`` (one 32-bit entropy word) are supported, which covers the job seeds
(``< 2**31``) of :mod:`sb3_vbppe.rollout.engine`.
"""

from __future__ import annotations

import numpy as np

_M32 = np.uint64(0xFFFFFFFF)
# numpy's SeedSequence constants (numpy/random/bit_generator.pyx).
_INIT_A, _MULT_A = np.uint64(0x43B0D7E5), np.uint64(0x931E8875)
_INIT_B, _MULT_B = np.uint64(0x8B51F9DD), np.uint64(0x58F38DED)
_MIX_MULT_L, _MIX_MULT_R = np.uint64(0xCA01F9DD), np.uint64(0x4973F715)
_XSHIFT = np.uint64(16)
_POOL_SIZE = 4
# PCG64's default 128-bit multiplier (pcg64.h), high and low 64-bit halves.
_PCG_MULT = (np.uint64(0x2360ED051FC65DA4), np.uint64(0x4385DF649FCCF645))


def _hashmix(value: np.ndarray, hash_const: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    value = value ^ hash_const
    hash_const = (hash_const * _MULT_A) & _M32
    value = (value * hash_const) & _M32
    return value ^ (value >> _XSHIFT), hash_const


def _mix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    result: np.ndarray = np.bitwise_and(np.subtract(np.multiply(x, _MIX_MULT_L), np.multiply(y, _MIX_MULT_R)), _M32)
    return result ^ (result >> _XSHIFT)


def _seed_state(seeds: np.ndarray) -> list[np.ndarray]:
    """``SeedSequence(seed).generate_state(4, np.uint64)`` per seed, as four uint64 arrays."""
    hash_const = np.full(seeds.shape, _INIT_A, dtype=np.uint64)
    pool = []
    for i in range(_POOL_SIZE):
        word = seeds if i == 0 else np.zeros_like(seeds)
        mixed, hash_const = _hashmix(word, hash_const)
        pool.append(mixed)
    for i_src in range(_POOL_SIZE):
        for i_dst in range(_POOL_SIZE):
            if i_src != i_dst:
                hashed, hash_const = _hashmix(pool[i_src], hash_const)
                pool[i_dst] = _mix(pool[i_dst], hashed)
    hash_const = np.full(seeds.shape, _INIT_B, dtype=np.uint64)
    words = []
    for i_dst in range(8):
        value = pool[i_dst % _POOL_SIZE] ^ hash_const
        hash_const = (hash_const * _MULT_B) & _M32
        value = (value * hash_const) & _M32
        words.append(value ^ (value >> _XSHIFT))
    return [words[2 * i] | (words[2 * i + 1] << np.uint64(32)) for i in range(4)]  # little-endian pairs


def _mulhi64(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a0, a1, b0, b1 = a & _M32, a >> np.uint64(32), b & _M32, b >> np.uint64(32)
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    middle = (p00 >> np.uint64(32)) + (p01 & _M32) + (p10 & _M32)
    return p11 + (p01 >> np.uint64(32)) + (p10 >> np.uint64(32)) + (middle >> np.uint64(32))


def _step(high: np.ndarray, low: np.ndarray, inc: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``state = state * MULT + inc`` modulo 2**128."""
    mult_high, mult_low = _PCG_MULT
    new_low = low * mult_low
    new_high = _mulhi64(low, np.full_like(low, mult_low)) + low * mult_high + high * mult_low
    sum_low = new_low + inc[1]
    carry = (sum_low < new_low).astype(np.uint64)
    return new_high + inc[0] + carry, sum_low


def _next_double(high: np.ndarray, low: np.ndarray) -> np.ndarray:
    """PCG64's XSL-RR output of a state, then numpy's ``next_double``."""
    xored = high ^ low
    rot = high >> np.uint64(58)
    out = (xored >> rot) | (xored << ((np.uint64(64) - rot) & np.uint64(63)))
    return (out >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


def seeded_uniform(seeds: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """
    ``np.stack([np.random.default_rng(s).uniform(low, high) for s in seeds])``, without building the generators.

    :param seeds: integer seeds in ``[0, 2**32)``, shape ``(n,)``
    :param low: lower bounds, shape ``(d,)``
    :param high: upper bounds, shape ``(d,)``
    :return: the draws, shape ``(n, d)`` (float64)
    """
    seeds = np.asarray(seeds)
    if seeds.size and (seeds.min() < 0 or seeds.max() >= 2**32):
        raise ValueError(f"seeds must be in [0, 2**32), got min {seeds.min()} and max {seeds.max()}")
    state = _seed_state(seeds.astype(np.uint64))
    initstate, initseq = (state[0], state[1]), (state[2], state[3])
    inc_low = (initseq[1] << np.uint64(1)) | np.uint64(1)
    inc_high = (initseq[0] << np.uint64(1)) | (initseq[1] >> np.uint64(63))
    inc = (inc_high, inc_low)
    zero = np.zeros_like(inc_low)
    high_s, low_s = _step(zero, zero, inc)
    low_sum = low_s + initstate[1]
    high_s = high_s + initstate[0] + (low_sum < low_s).astype(np.uint64)
    high_s, low_s = _step(high_s, low_sum, inc)
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    span = high - low
    draws = np.empty((seeds.shape[0], low.shape[0]))
    for d in range(low.shape[0]):
        high_s, low_s = _step(high_s, low_s, inc)
        draws[:, d] = low[d] + span[d] * _next_double(high_s, low_s)
    return draws

"""The hopper's D4 symmetry, as linear maps on observations and actions.

The robot maps onto itself under the 8 rotations and reflections of its square frame about the vertical
axis; the world (gravity, the floor) is invariant under them too. A symmetry g acts on an observation by
rotating every node vector with R_g and relabelling the corners (and with them the cables), and on an
action by relabelling the cables. A linear policy that respects the symmetry satisfies
W P_g = Q_g W for all g: a vertical bounce, which is symmetric, can then only produce symmetric cable
motions, and a tilt one way produces the mirrored response to a tilt the other way.

`equivariant_projection` is the orthogonal projection (group average) onto such W. Used on ARS's search
directions, it restricts the search to symmetric linear policies: still W x, with shared parameters.
"""

from __future__ import annotations

import itertools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hopper_mjx.env import CABLES, NODE_SITES, HopperEnv
from hopper_mjx.pairwise import pairwise_sum


def _group() -> list[np.ndarray]:
    """The 8 planar rotation/reflection matrices of D4, as 3x3 matrices acting on (x, y, z)."""
    mats = []
    for k, flip in itertools.product(range(4), (False, True)):
        c, s = np.round(np.cos(k * np.pi / 2)), np.round(np.sin(k * np.pi / 2))
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        mats.append(rot @ np.diag([-1.0, 1.0, 1.0]) if flip else rot)
    return mats


def representations(env: HopperEnv) -> tuple[np.ndarray, np.ndarray]:
    """(P, Q): for each of the 8 symmetries, the observation map (44x44 for the body, plus the task's
    observations) and the 8x8 action map."""
    m = env.mj_model
    local = np.stack([m.site(name).pos for name in NODE_SITES])
    bodies = [int(m.site(name).bodyid[0]) for name in NODE_SITES]
    # Cable i joins an end node (leg) and a corner node (frame): find both from the tendon's sites.
    ends = []
    for name in CABLES:
        adr = int(m.tendon_adr[m.tendon(name).id])
        sites = [NODE_SITES.index(m.site(int(m.wrap_objid[adr + j])).name) for j in range(2)]
        ends.append(tuple(sites))
    n_nodes, n_cables = len(NODE_SITES), len(CABLES)
    p_all, q_all = [], []
    for rot in _group():
        node_map = []
        for i in range(n_nodes):
            image = rot @ local[i]
            j = next(
                j
                for j in range(n_nodes)
                if bodies[j] == bodies[i] and np.allclose(local[j], image, atol=1e-9)
            )
            node_map.append(j)
        cable_map = [_cable_image(ends, c, node_map) for c in range(n_cables)]
        p = np.zeros((env.observation_size, env.observation_size))
        for c, c2 in enumerate(cable_map):
            p[c2, c] = 1.0
        for block in (n_cables, n_cables + 3 * n_nodes):
            for i, j in enumerate(node_map):
                p[block + 3 * j : block + 3 * j + 3, block + 3 * i : block + 3 * i + 3] = rot
        _task_block(p, rot, env.task, n_cables + 6 * n_nodes)
        q = np.zeros((n_cables, n_cables))
        for c, c2 in enumerate(cable_map):
            q[c2, c] = 1.0
        p_all.append(p)
        q_all.append(q)
    return np.stack(p_all), np.stack(q_all)


def _task_block(p: np.ndarray, rot: np.ndarray, task: Any, start: int) -> None:
    """The task's observations in `p` from index `start`: unchanged by the symmetry (an apex, a
    clock), except the (x, y) pairs its `vector_observations` name, which turn as the body's do."""
    for k in range(task.observation_size):
        p[start + k, start + k] = 1.0
    for k in task.vector_observations:
        p[start + k : start + k + 2, start + k : start + k + 2] = rot[:2, :2]


def _cable_image(ends: list[tuple[int, int]], cable: int, node_map: list[int]) -> int:
    a, b = ends[cable]
    image = {node_map[a], node_map[b]}
    return next(c for c, pair in enumerate(ends) if set(pair) == image)


def _group_average(terms: jax.Array) -> jax.Array:
    """The mean over the group axis (leading) of one term per symmetry, summed pairwise
    (`pairwise_sum`): each term is a signed permutation of the input, so for an input that is already
    symmetric all terms are equal and the average returns it bit for bit (a policy file's statistics,
    read back by `start_from`, or a projected W)."""
    return pairwise_sum(terms) / terms.shape[0]


def equivariant_projection(env: HopperEnv):
    """W -> (1/8) sum_g Q_g^T W P_g: the nearest W (Frobenius) with W P_g = Q_g W for every g."""
    p, q = (jnp.asarray(a, jnp.float32) for a in representations(env))

    def project(weights):
        return _group_average(jnp.einsum("gba,...bc,gcd->g...ad", q, weights, p))

    return project


def symmetric_statistics(env: HopperEnv):
    """(mean, var) -> their group averages, so whitening commutes with every symmetry."""
    p, _ = representations(env)
    signed, unsigned = jnp.asarray(p, jnp.float32), jnp.asarray(np.abs(p), jnp.float32)

    def symmetrize(mean, var):
        mean_terms = jnp.einsum("gab,b->ga", signed, mean)
        var_terms = jnp.einsum("gab,b->ga", unsigned, var)
        return _group_average(mean_terms), _group_average(var_terms)

    return symmetrize

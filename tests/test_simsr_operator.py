"""Numerical check of the SimSR operator: learned cosine distances reach its tabular fixed point.

The MDP. Eight states under a fixed policy with *deterministic* transitions x -> f(x) and
state rewards r(x) in [0, 0.1], gamma = 0.9. The SimSR operator (Theorem 2)

    F U(x, y) = |r(x) - r(y)| + gamma * E_{x' ~ P_x, y' ~ P_y} U(x', y')

is a gamma-contraction; iterating it from 0 gives its tabular fixed point U*.

Why deterministic transitions. With stochastic transitions and the independent coupling the
operator uses, U*(x, x) = gamma * E U(x', x'') > 0: the fixed point has a nonzero diagonal,
which a cosine distance 1 - phi(x).phi(x) = 0 can never represent, and the sample-based loss
is then fitting an unreachable target (pairs of distinct transitions out of the same state
pull the distance up, the zero self-distance pins it down). Comparing only off-diagonal
entries would not fix this: the mismatch leaks into them through the bootstrap. For
deterministic transitions U*(x, x) = gamma * U*(f(x), f(x)) = 0, and for this MDP 1 - U* is
positive semi-definite with a unit diagonal (checked below): U* is *exactly* the cosine-distance
matrix of some unit vectors in D >= S dimensions. So a learner that does what the paper says
must converge to U* itself, and we can test the strongest agreement: entrywise.

The learner. Free embeddings E (S, D), L2-normalised in the forward pass (the paper's unit
sphere), trained with the project's own ``SimSRBasic`` objective (Theorem 2) on minibatches
of transitions sampled from the MDP, next-state targets from a momentum (EMA, tau as in the
paper) copy of E, exactly as the agent does with its momentum encoder. Reward scale keeps U*
inside the cosine distance's range [0, 2] (max U* ~ 0.62), so no target is out of reach.

Assertions: max |cos-bar - U*| over off-diagonal pairs < 0.03 (U* entries are up to 0.62;
random initial embeddings are off by > 0.5); Pearson correlation > 0.99 on off-diagonal
pairs (the diagonal is 0 on both sides by construction, it would only inflate the score);
the bisimilar pair (states 0 and 7: same reward, same successor) collapses to distance ~0;
and the learned distances are much closer to U* than to the one-step reward distance
|r(x) - r(y)| (the bootstrap term matters). Runs in about a second.
"""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from conftest import objective
from simsr.nn import soft_update
from simsr.objectives import Latents
from simsr.testing import single_thread

SUCCESSOR = np.array([1, 2, 3, 0, 5, 6, 4, 1])  # two cycles (0-1-2-3, 4-5-6); state 7 feeds the first
REWARD = 0.1 * np.array([0.0, 0.3, 1.0, 0.5, 0.2, 0.9, 0.6, 0.0])  # r(7) = r(0): 0 ~ 7 bisimilar
GAMMA = 0.9
EMBED_DIM = 8
BATCH = 32
STEPS = 1500
LR = 0.03
EMA_TAU = 0.05  # the paper's encoder EMA
FIXED_POINT_ITERS = 400  # 0.9^400 ~ 5e-19


def tabular_fixed_point(successor, reward, gamma, iters):
    """Iterate U <- |r_i - r_j| + gamma * P U P^T (independent coupling) from U = 0."""
    n = len(reward)
    P = np.zeros((n, n))
    P[np.arange(n), successor] = 1.0
    R = np.abs(reward[:, None] - reward[None, :])
    U = np.zeros((n, n))
    for _ in range(iters):
        U = R + gamma * P @ U @ P.T
    return U, R, P


def cosine_distances(embeddings):
    z = F.normalize(embeddings.detach(), dim=1)
    return (1.0 - z @ z.T).numpy()


def test_fixed_point_is_a_cosine_distance_matrix():
    U, R, P = tabular_fixed_point(SUCCESSOR, REWARD, GAMMA, FIXED_POINT_ITERS)
    np.testing.assert_allclose(U, R + GAMMA * P @ U @ P.T, atol=1e-12)  # it is the fixed point
    np.testing.assert_allclose(np.diag(U), 0.0, atol=1e-12)
    assert U[0, 7] == pytest.approx(0.0, abs=1e-12)
    assert 0.0 <= U.min() and U.max() < 2.0
    assert np.linalg.eigvalsh(1.0 - U).min() > -1e-9  # Gram matrix of unit vectors in R^S


def test_learned_cosine_distances_reach_the_fixed_point():
    U, R, _ = tabular_fixed_point(SUCCESSOR, REWARD, GAMMA, FIXED_POINT_ITERS)
    n = len(REWARD)
    off = ~np.eye(n, dtype=bool)
    with single_thread():  # tiny tensors: threading only adds overhead
        gen = torch.Generator().manual_seed(0)
        online = torch.nn.Embedding(n, EMBED_DIM)
        torch.nn.init.normal_(online.weight, generator=gen)
        momentum = torch.nn.Embedding(n, EMBED_DIM).requires_grad_(False)
        momentum.load_state_dict(online.state_dict())
        simsr_basic = objective("simsr_basic", EMBED_DIM, 1, GAMMA)
        opt = torch.optim.Adam(online.parameters(), lr=LR)
        succ = torch.as_tensor(SUCCESSOR)
        rew = torch.as_tensor(REWARD, dtype=torch.float32)

        initial_error = np.abs(cosine_distances(online.weight) - U)[off].max()
        for _ in range(STEPS):
            x = torch.randint(n, (BATCH,), generator=gen)  # transitions (x, r(x), f(x))
            z = F.normalize(online(x), dim=1)
            with torch.no_grad():
                z_hat_next = F.normalize(momentum(succ[x]), dim=1)
            loss, _ = simsr_basic(Latents(z=z, z_hat_next=z_hat_next), {"reward": rew[x, None]})
            opt.zero_grad()
            loss.backward()
            opt.step()
            soft_update(momentum, online, EMA_TAU)

    C = cosine_distances(online.weight)
    err = np.abs(C - U)[off]
    pearson = np.corrcoef(C[off], U[off])[0, 1]
    assert initial_error > 0.5
    assert err.max() < 0.03, f"max abs error {err.max():.4f}"
    assert pearson > 0.99, f"Pearson {pearson:.4f}"
    assert C[0, 7] < 0.01
    assert err.mean() < 0.2 * np.abs(C - R)[off].mean()

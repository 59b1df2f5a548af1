"""The start without control: the datum model of one photo pair.

The candidate pairs are those with most common points (models.py, from the
sparse co-visibility matrix); each is oriented by the linear coplanarity
condition and the strict relative orientation (estimators.coplanarity,
estimators.relative) and judged by its agreeing points and the width of its
intersection (models.pair_score).  The best pair defines the *model frame*:
its first photo at the origin with the identity rotation, the base of
length 1.  A near-planar pair leaves two solutions; each is grown by a few
photos and the one whose network fits better is kept.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
import scipy.sparse as sp

from ..estimators.coplanarity import PairReport, PairSolution, relative_orientation
from .growth import grow
from .models import MIN_PAIR, agrees, candidate_pairs, pair_score, pair_vectors
from .observations import Observations
from .state import Network
from .triangulation import triangulate

#: candidate pairs (most common points first) that may be oriented
DATUM_CANDIDATES = 10
#: the search ends after this many oriented pairs, or after STOP_EARLY_AFTER when the best
#: pair's score reaches STOP_SHARE of the common points of the pair at hand
MAX_TRIED = 6
STOP_EARLY_AFTER = 2
STOP_SHARE = 0.5
#: pairs with fewer common points than this share of the best score are not tried (after MIN_TRIED)
WEAK_PAIR_SHARE = 0.3
MIN_TRIED = 3
#: photos each solution of an ambiguous (planar) pair is grown by before they are compared
AMBIGUITY_PHOTOS = 3

DATUM_METHOD = "relative orientation (linear coplanarity + strict), datum model"
NEAR_PLANAR_METHOD = ("relative orientation (linear coplanarity: near-planar, search of the near-null space; "
                      "strict), datum model")


def choose_datum(obs: Observations, use: np.ndarray, th_red: np.ndarray, C: sp.csr_matrix,
                 allowed: Optional[np.ndarray] = None):
    """Orient the candidate pairs (of photos ``allowed``) and keep the best datum model:
    ((score, i, j, PairReport) or None, {(i, j): PairReport} of every pair tried)."""
    pairs = candidate_pairs(C, MIN_PAIR, limit=DATUM_CANDIDATES, allowed=allowed)
    best = None
    report: dict = {}
    tried = 0
    for k, (i, j, n) in enumerate(pairs):
        if best is not None and n < WEAK_PAIR_SHARE * best[0] and tried >= MIN_TRIED:
            break
        common, ma, mb, *_ = pair_vectors(obs, use, i, j)
        if len(common) < MIN_PAIR:
            continue
        tried += 1
        th = float(np.median(th_red[ma]))
        rep = relative_orientation(obs.d[ma], obs.d[mb], th_dy=th)
        report[(i, j)] = rep
        if not rep.solutions or rep.short_base or not agrees(rep, len(common), th, 1 / obs.px_to_red[ma[0]]):
            continue
        sol = rep.solutions[0]
        score = pair_score(int(sol.inliers.sum()), sol.angle)
        if best is None or score > best[0]:
            best = (score, i, j, rep)
        # a wide, well-filled pair ends the search early; and no later pair can score more than
        # its common points (pair_score: the agreeing points times at most 1), so a best score
        # that reaches the next pair's count cannot be beaten (the choice is the same)
        if tried >= MAX_TRIED or (best[0] >= STOP_SHARE * n and tried >= STOP_EARLY_AFTER) \
                or (k + 1 < len(pairs) and best[0] >= pairs[k + 1][2]):
            break
    return best, report


def seed_pair(net: Network, obs: Observations, use: np.ndarray, th_red: np.ndarray, i: int, j: int,
              sol: PairSolution) -> None:
    """Put the pair (i, j) into the network in its model frame and intersect its points."""
    net.R[i] = sol.M.T
    net.X0[i] = 0.0
    net.R[j] = sol.N.T
    net.X0[j] = sol.B
    net.oriented[[i, j]] = True
    net.method[i] = net.method[j] = DATUM_METHOD
    triangulate(net, obs, use, th_red)


def fit_score(net: Network, obs: Observations, use: np.ndarray) -> float:
    """How well a young network fits (lower is better): the median residual
    (px) of its live marks, slightly favouring more oriented photos."""
    live = np.flatnonzero(net.live(obs, use))
    if len(live) == 0:
        return np.inf
    r, _ = net.residuals(obs, live)
    e = np.linalg.norm(r, axis=1) / obs.px_to_red[live]
    return float(np.median(e)) * (1 + 1.0 / max(1, net.oriented.sum()))


def datum_model(net: Network, obs: Observations, use: np.ndarray, th_red: np.ndarray, C: sp.csr_matrix,
                allowed: Optional[np.ndarray] = None
                ) -> tuple[Network, Optional[tuple[int, int, PairReport]], str]:
    """Start the network from the best datum model among the photos ``allowed``:
    (the network, (i, j, its PairReport), ""), or (net, None, why no pair gives
    a model).  ``net`` is filled when the pair is not ambiguous; otherwise a new
    network is returned."""
    P = obs.P
    best, report = choose_datum(obs, use, th_red, C, allowed)
    if best is None:
        msgs = [f"photos {P.photos[i].id}-{P.photos[j].id}: {rep.message}" for (i, j), rep in report.items()
                if rep.message]
        return net, None, (f"no pair of photos gives a model ({MIN_PAIR} common points and a base are needed)"
                           + (": " + "; ".join(msgs[:3]) if msgs else ""))
    score, i, j, rep = best
    sols = rep.solutions[:2]
    m, n = P.n_photos, P.n_points
    if len(sols) > 1 and m > 2:
        # planar two-fold ambiguity: let a few more photos decide
        trials = []
        for sol in sols:
            t = Network.empty(m, n)
            seed_pair(t, obs, use, th_red, i, j, sol)
            grow(t, obs, use, th_red, limit=AMBIGUITY_PHOTOS)
            trials.append((fit_score(t, obs, use), t, sol))
        trials.sort(key=lambda x: x[0])
        net = trials[0][1]
    else:
        seed_pair(net, obs, use, th_red, i, j, sols[0])
    if rep.near_planar:  # said where the method of the pair is, not as a warning: nothing is wrong
        net.method[i] = net.method[j] = NEAR_PLANAR_METHOD
    return net, (i, j, rep), ""

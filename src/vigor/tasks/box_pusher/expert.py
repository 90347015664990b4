"""The synthetic expert of the Box Pusher: versatile, successful pushes found on the simulator.

Per context, three *push strategies* start from different hand-made paths (:func:`strategy_paths`): a push
from behind through the box's centre line and pushes 2.5 cm off centre to the left (+y) and to the right
(-y), each a minimum-jerk straight line from 3 cm behind the box to behind the target box. Each
strategy's ProMP parameters (14: 7 bases x x, y, in 0.1 m) are then refined by the cross-entropy method
on the ``stage`` simulation, all contexts and strategies batched into one :func:`~vigor.tasks.box_pusher.
physics.simulate` call per generation: ``POPULATION`` samples around each strategy's mean (the mean itself
and the best sample so far are always re-used), the ``ELITES`` cheapest give the next mean and standard
deviation (floored at ``MIN_STD``). The cost is the mean corner distance to the target
(:func:`~vigor.tasks.box_pusher.task.corner_distance`) plus a small smoothness term
(``SMOOTHNESS`` x the sum of squared second differences of the path, m^2). A strategy stops once its best
cost is below ``GOOD_ENOUGH``, and a context stops once 2 of its strategies are accepted.

The demonstrations of a context are the best sample of each strategy that reached ``ACCEPT_DISTANCE``
(1.2 cm, a margin under the 1.5 cm success threshold), best first; missing ones are filled with the
accepted samples farthest (mean path distance) from those already chosen. A context needs at least
``min(2, num_demos)`` accepted strategies; a context without them raises ``ExpertFailure``. The
simulation is deterministic (bit-identical for any batch composition), so the stored demonstrations
(rollouts of the stored weights) re-simulate to the same final poses.
"""

from __future__ import annotations

import numpy as np
import torch

from vigor.tasks.base import ExpertDemonstrations, ExpertFailure, Task
from vigor.tasks.box_pusher.scene import BOX_HALF_SIZE, BOX_START, ROD_RADIUS
from vigor.tasks.box_pusher.task import NUM_STRATA, corner_distance, target_poses

#: Lateral contact offsets (m, box frame, +y = left) of the three strategies: centre, left, right.
STRATEGY_OFFSETS = (0.0, 0.03, -0.03)
STRATEGY_NAMES = ("centre", "left", "right")
POPULATION = 24
ELITES = 5
GENERATIONS = 10
INITIAL_STD = 0.15  # in parameter units (0.1 m): 1.5 cm
MIN_STD = 0.01
SMOOTHNESS = 100.0
GOOD_ENOUGH = 0.005  # m
ACCEPT_DISTANCE = 0.012  # m
#: Candidate contexts drawn per needed demonstration context by :func:`expert_contexts_and_demos`.
CANDIDATES_PER_CONTEXT = 2


def _minimum_jerk(start: np.ndarray, end: np.ndarray, num_steps: int) -> np.ndarray:
    """``[..., T, 2]`` rest-to-rest straight paths from ``start [..., 2]`` to ``end [..., 2]``."""
    s = np.linspace(0.0, 1.0, num_steps)
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    return start[..., None, :] + blend[:, None] * (end - start)[..., None, :]


def strategy_paths(contexts: np.ndarray, num_steps: int) -> np.ndarray:
    """Initial planned paths ``[C, S, T, 2]`` (m, world) of the strategies for contexts ``[C, 3]``."""
    contexts = np.asarray(contexts, dtype=np.float64)
    offsets = np.asarray(STRATEGY_OFFSETS)
    behind = BOX_HALF_SIZE[0] + ROD_RADIUS
    start = np.stack(
        (np.full_like(offsets, BOX_START[0] - behind - 0.03), BOX_START[1] + offsets), axis=-1
    )  # [S, 2]
    target = BOX_START + contexts  # [C, 3]
    cos, sin = np.cos(target[:, 2])[:, None], np.sin(target[:, 2])[:, None]
    # the contact point behind the target box, at the strategy's offset, in the target's frame
    end = np.stack(
        (target[:, :1] - behind * cos - offsets * sin, target[:, 1:2] - behind * sin + offsets * cos), -1
    )  # [C, S, 2]
    return _minimum_jerk(np.broadcast_to(start, end.shape), end, num_steps)


def _cost(task: Task, paths: np.ndarray, contexts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(cost, corner distance)`` ``[M]`` of planned paths ``[M, T, 2]`` in contexts ``[M, 3]``."""
    final = task.simulate(paths, mode="stage").final_pose
    distance = corner_distance(torch.as_tensor(final), target_poses(contexts)).numpy()
    second = paths[:, 2:] - 2 * paths[:, 1:-1] + paths[:, :-2]
    return distance + SMOOTHNESS * (second**2).sum(axis=(1, 2)), distance


def cem_search(
    task: Task, contexts: np.ndarray, rng: np.random.Generator, generations: int = GENERATIONS
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The cross-entropy search of every strategy in every context.

    Returns:
        ``(weights [C, S, G, D], distance [C, S, G], best [C, S, D], best_distance [C, S])``: every
        evaluated sample (``G`` of them per strategy, ``inf`` where a strategy had stopped), and the
        cheapest sample of each strategy.
    """
    promp = task.promp
    C, S, D = len(contexts), len(STRATEGY_OFFSETS), promp.num_params
    initial = strategy_paths(contexts, promp.num_steps)
    mean = promp.fit(initial)  # [C, S, D]
    std = np.full((C, S, D), INITIAL_STD)
    best = mean.copy()
    best_cost = np.full((C, S), np.inf)
    best_distance = np.full((C, S), np.inf)
    history_w, history_d = [], []
    for _ in range(generations):
        # a strategy stops when good enough, a context once 2 strategies are accepted (the third
        # demonstration then comes from the accepted samples, see box_pusher_expert)
        done = (best_distance < ACCEPT_DISTANCE).sum(axis=1, keepdims=True) >= 2
        active = (best_cost > GOOD_ENOUGH) & ~done
        if not active.any():
            break
        samples = mean[..., None, :] + std[..., None, :] * rng.standard_normal((C, S, POPULATION, D))
        samples[..., 0, :] = mean
        samples[..., 1, :] = best
        chosen = samples[active]  # [A, P, D]
        flat = chosen.reshape(-1, D)
        paths = promp.rollout(flat)
        repeated = np.repeat(np.broadcast_to(contexts[:, None], (C, S, 3))[active], POPULATION, axis=0)
        cost, distance = (v.reshape(-1, POPULATION) for v in _cost(task, paths, repeated))
        order = np.argsort(cost, axis=1)
        rows = np.arange(len(chosen))[:, None]
        elite = chosen[rows, order[:, :ELITES]]  # [A, E, D]
        mean[active] = elite.mean(axis=1)
        std[active] = np.maximum(elite.std(axis=1), MIN_STD)
        top = order[:, 0]
        improved = cost[np.arange(len(chosen)), top] < best_cost[active]
        index = np.flatnonzero(active.ravel())[improved]
        best.reshape(-1, D)[index] = chosen[np.arange(len(chosen)), top][improved]
        best_cost.ravel()[index] = cost[np.arange(len(chosen)), top][improved]
        best_distance.ravel()[index] = distance[np.arange(len(chosen)), top][improved]
        full_w = np.zeros((C, S, POPULATION, D))
        full_d = np.full((C, S, POPULATION), np.inf)
        full_w[active], full_d[active] = chosen, distance
        history_w.append(full_w)
        history_d.append(full_d)
    return np.concatenate(history_w, 2), np.concatenate(history_d, 2), best, best_distance


def _path_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean point-wise distance of paths ``[..., T, 2]``."""
    return np.linalg.norm(a - b, axis=-1).mean(-1)


def box_pusher_expert(
    task: Task, contexts: np.ndarray, num_demos: int, rng: np.random.Generator
) -> ExpertDemonstrations:
    """``num_demos`` accepted pushes per given context (module docstring): weights ``[C, N, 14]`` and
    their rollouts ``[C, N, 50, 2]``; ``ExpertFailure`` when a context has too few successful strategies."""
    contexts = np.asarray(contexts, dtype=np.float64)
    history_w, history_d, best, best_distance = cem_search(task, contexts, rng)
    demos = np.empty((len(contexts), num_demos, task.promp.num_params))
    for c in range(len(contexts)):
        if not _accepted(best_distance[c : c + 1], num_demos)[0]:
            raise ExpertFailure(
                f"box-pusher expert: context {c} {np.round(contexts[c], 3).tolist()} has too few "
                f"successful strategies (best distances {np.round(best_distance[c], 4).tolist()})"
            )
        demos[c] = _select(task, history_w[c], history_d[c], best[c], best_distance[c], num_demos)
    return ExpertDemonstrations(weights=demos, trajectories=task.promp.rollout(demos))


def _accepted(best_distance: np.ndarray, num_demos: int) -> np.ndarray:
    """``[C]`` whether a context has enough accepted strategies."""
    return (best_distance < ACCEPT_DISTANCE).sum(axis=1) >= min(2, num_demos)


def expert_contexts_and_demos(
    task: Task, num_contexts: int, num_demo_contexts: int, num_demos: int, rng: np.random.Generator
) -> tuple[np.ndarray, ExpertDemonstrations]:
    """Contexts ``[num_contexts, 3]`` whose first ``num_demo_contexts`` have demonstrations.

    Candidate demonstration contexts are drawn (``task.sample_contexts``, whose index pattern stratifies
    them, see the task module) ``CANDIDATES_PER_CONTEXT`` per needed context, searched, and those where
    fewer than 2 strategies succeed are dropped: the demonstration contexts are the ones the expert can
    reach. They are kept in blocks of 6 that each hold every (residual stratum, side) cell once, so any
    prefix of ``6 k`` contexts is balanced; the remaining contexts are fresh draws (no demonstrations).
    """
    cells = 2 * NUM_STRATA
    if num_demo_contexts % cells:
        raise ValueError(f"num_demo_contexts must be a multiple of {cells} (balanced blocks)")
    per_cell = num_demo_contexts // cells
    kept: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(cells)]
    rounds = 0
    while min(len(k) for k in kept) < per_cell:
        rounds += 1
        if rounds > 5:
            raise ExpertFailure("box-pusher expert: too few reachable contexts after 5 rounds of candidates")
        missing = max(per_cell - len(k) for k in kept)
        candidates = task.sample_contexts(cells * CANDIDATES_PER_CONTEXT * missing, rng)
        needed = np.array([len(kept[i % cells]) < per_cell for i in range(len(candidates))])
        candidates = candidates[needed]
        cell_of = np.flatnonzero(needed) % cells
        history_w, history_d, best, best_distance = cem_search(task, candidates, rng)
        ok = _accepted(best_distance, num_demos)
        for i in np.flatnonzero(ok):
            if len(kept[cell_of[i]]) < per_cell:
                weights = _select(task, history_w[i], history_d[i], best[i], best_distance[i], num_demos)
                kept[cell_of[i]].append((candidates[i], weights))
    order = [kept[cell][block] for block in range(per_cell) for cell in range(cells)]
    demo_contexts = np.stack([c for c, _ in order]) if order else np.empty((0, 3))
    weights = np.stack([w for _, w in order]) if order else np.empty((0, num_demos, task.promp.num_params))
    rest = task.sample_contexts(num_contexts - num_demo_contexts, rng)
    contexts = np.concatenate((demo_contexts, rest))
    return contexts, ExpertDemonstrations(weights=weights, trajectories=task.promp.rollout(weights))


def _select(
    task: Task,
    history_w: np.ndarray,
    history_d: np.ndarray,
    best: np.ndarray,
    best_distance: np.ndarray,
    num_demos: int,
) -> np.ndarray:
    """``[num_demos, D]`` demonstrations of one context from its search (module docstring).

    Args:
        history_w: ``[S, G, D]``; history_d: ``[S, G]``; best: ``[S, D]``; best_distance: ``[S]``.
    """
    promp = task.promp
    accepted = np.flatnonzero(best_distance < ACCEPT_DISTANCE)
    accepted = accepted[np.argsort(best_distance[accepted])]
    chosen = [best[s] for s in accepted[:num_demos]]
    pool = history_w[history_d < ACCEPT_DISTANCE]
    pool_paths = promp.rollout(pool)
    while len(chosen) < num_demos:
        separation = np.min([_path_distance(pool_paths, promp.rollout(w)[None]) for w in chosen], axis=0)
        chosen.append(pool[int(np.argmax(separation))])
    return np.stack(chosen)

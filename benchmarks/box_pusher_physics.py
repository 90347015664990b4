"""Convergence and speed of the Box Pusher physics: which settings are accurate enough, and fastest.

    python benchmarks/box_pusher_physics.py            # the full table
    python benchmarks/box_pusher_physics.py --quick    # fewer timing episodes and repeats

Every candidate setting simulates the named reference pushes (``convergence.reference_pushes``) and
``--random`` seeded random pushes (``convergence.random_pushes``) and is compared with the 0.5 ms
reference (``convergence.REFERENCE_SETTINGS``); it passes when every push's final box pose is within
``convergence.POSITION_TOLERANCE`` and ``convergence.ANGLE_TOLERANCE`` of the reference's. The chosen
setting is the passing one with the fewest physics steps per episode, and among those the one with the
largest margin (the per-step costs of the solvers and integrators differ by less than this shared
machine's timing noise). Throughput is episodes per second (a 2.5 s push plus 0.5 s settling) on 1 and 2
threads, the best of several repeats on ``--episodes`` perturbed reference pushes.

Also printed: the reference's own noise (0.25 ms against 0.5 ms), the free box (``box_joints="free"``)
against its own 0.5 ms reference, and the three simulation backends at the chosen setting.
"""

from __future__ import annotations

import argparse
import functools
import os
import time
from dataclasses import dataclass, replace

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from vigor.tasks.box_pusher.convergence import (  # noqa: E402
    ANGLE_TOLERANCE,
    POSITION_TOLERANCE,
    REFERENCE_SETTINGS,
    convergence_errors,
    random_pushes,
    reference_pushes,
)
from vigor.tasks.box_pusher.panda_execution import simulate_panda  # noqa: E402
from vigor.tasks.box_pusher.physics import BACKENDS, PushSettings, simulate, with_options  # noqa: E402


@dataclass
class Candidate:
    label: str
    settings: PushSettings


def candidates() -> list[Candidate]:
    """Timesteps 1, 2, 4 ms with both integrators and both solvers, control held over 10-20 ms, pyramidal
    cones, a looser tolerance, and the known-bad 10 ms step."""
    base = PushSettings()
    out = []
    for dt in (0.001, 0.002, 0.004):
        for integrator in ("euler", "implicitfast"):
            for solver in ("newton", "cg"):
                settings = with_options(base, timestep=dt, solver=solver, integrator=integrator)
                out.append(Candidate(f"{dt * 1e3:g} ms {solver} {integrator}", settings))
    implicit = {"integrator": "implicitfast"}
    out += [
        Candidate(
            "2 ms newton implicitfast, ctrl 10 ms",
            replace(with_options(base, timestep=0.002, **implicit), control_period=5),
        ),
        Candidate(
            "4 ms newton implicitfast, ctrl 20 ms",
            replace(with_options(base, timestep=0.004, **implicit), control_period=5),
        ),
        Candidate(
            "2 ms newton implicitfast pyramidal",
            with_options(base, timestep=0.002, cone="pyramidal", **implicit),
        ),
        Candidate(
            "2 ms newton implicitfast tol 1e-8",
            with_options(base, timestep=0.002, tolerance=1e-8, **implicit),
        ),
        Candidate("10 ms newton implicitfast", with_options(base, timestep=0.01, **implicit)),
    ]
    return out


def timing_paths(episodes: int, seed: int = 0) -> np.ndarray:
    """``[episodes, 50, 2]``: the reference pushes cycled, each shifted by up to 5 mm so none repeats."""
    pushes = np.stack(list(reference_pushes().values()))
    rng = np.random.default_rng(seed)
    paths = pushes[np.arange(episodes) % len(pushes)]
    return paths + rng.uniform(-0.005, 0.005, (episodes, 1, 2))


def throughput(
    settings: PushSettings,
    paths: np.ndarray,
    nthread: int,
    repeats: int,
    backend="batch",
    mode: str = "stage",
) -> float:
    """Episodes per second, best of ``repeats``."""
    # compile and cache outside the timing
    execute = simulate_panda if mode == "panda" else functools.partial(simulate, backend=backend)
    execute(paths[:2], settings, nthread=nthread)
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        execute(paths, settings, nthread=nthread)
        best = min(best, time.perf_counter() - start)
    return len(paths) / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=64, help="episodes per timing run")
    parser.add_argument("--repeats", type=int, default=3, help="timing runs per setting (best is kept)")
    parser.add_argument("--random", type=int, default=64, help="random pushes besides the named ones")
    parser.add_argument("--quick", action="store_true", help="16 episodes, 1 repeat")
    args = parser.parse_args()
    if args.quick:
        args.episodes, args.repeats = 16, 1
    paths = timing_paths(args.episodes)
    named = reference_pushes()
    pushes = {**named, **random_pushes(args.random)}
    is_named = np.array([name in named for name in pushes])
    print(f"{len(named)} named reference pushes: {', '.join(named)}; {args.random} random pushes")
    print(f"tolerance: {POSITION_TOLERANCE * 1e3:g} mm and {ANGLE_TOLERANCE:g} rad on every push\n")

    reference = convergence_errors(REFERENCE_SETTINGS, REFERENCE_SETTINGS, pushes)  # the reference, once
    poses = reference.reference
    finer = convergence_errors(
        with_options(REFERENCE_SETTINGS, timestep=0.00025), pushes=pushes, reference_poses=poses
    )
    print(
        "reference noise (0.25 ms against the 0.5 ms reference): "
        f"max {finer.position.max() * 1e3:.2f} mm, {finer.angle.max():.4f} rad; "
        f"median {np.median(finer.position) * 1e3:.2f} mm, {np.median(finer.angle):.4f} rad\n"
    )

    header = (
        f"{'setting':38s} {'named mm':>8s} {'rad':>7s} {'random mm':>9s} {'rad':>7s} {'fails':>5s} "
        f"{'ep/s 1 thr':>10s} {'ep/s 2 thr':>10s}  pass"
    )
    print(header)
    print("-" * len(header))
    rows = []
    for candidate in candidates():
        errors = convergence_errors(candidate.settings, pushes=pushes, reference_poses=poses)
        ratio = np.maximum(errors.position / POSITION_TOLERANCE, errors.angle / ANGLE_TOLERANCE)
        rates = [throughput(candidate.settings, paths, n, args.repeats) for n in (1, 2)]
        steps = round(3.0 / candidate.settings.options.timestep)
        rows.append((candidate, errors.within_tolerance, steps, ratio.max(), rates))
        named_mm, named_rad = errors.position[is_named].max() * 1e3, errors.angle[is_named].max()
        random_mm, random_rad = errors.position[~is_named].max() * 1e3, errors.angle[~is_named].max()
        print(
            f"{candidate.label:38s} {named_mm:8.2f} {named_rad:7.4f} {random_mm:9.2f} {random_rad:7.4f} "
            f"{int((ratio > 1).sum()):5d} {rates[0]:10.1f} {rates[1]:10.1f}  "
            f"{'yes' if errors.within_tolerance else 'NO'}",
            flush=True,
        )
    passing = [row for row in rows if row[1]]
    chosen = min(passing, key=lambda row: (row[2], row[3]))[0] if passing else None
    print(f"\nchosen (fewest steps per episode, then largest margin): {chosen.label if chosen else 'none'}")

    free = with_options(REFERENCE_SETTINGS, box_joints="free")
    free_poses = convergence_errors(free, free).reference
    print("\nfree box (box_joints='free') on the named pushes, against its own 0.5 ms reference:")
    for label, dt in (("0.25 ms", 0.00025), ("2 ms", 0.002)):
        errors = convergence_errors(with_options(free, timestep=dt), reference_poses=free_poses)
        worst = int(
            np.argmax(np.maximum(errors.position / POSITION_TOLERANCE, errors.angle / ANGLE_TOLERANCE))
        )
        print(
            f"  {label:8s} max {errors.position.max() * 1e3:6.2f} mm {errors.angle.max():7.4f} rad "
            f"(worst: {errors.names[worst]})"
        )

    if chosen is not None:
        print(f"\nbackends at the chosen setting ({chosen.label}), episodes/s:")
        for backend in BACKENDS:
            rates = [throughput(chosen.settings, paths, n, args.repeats, backend) for n in (1, 2)]
            print(f"  {backend:8s} 1 thread {rates[0]:6.1f}   2 threads {rates[1]:6.1f}", flush=True)

    # the arm (``mode="panda"``: the Panda MJCF, IK every few steps) at the default settings; the stage at
    # the same settings is the ``batch`` line above when the chosen setting is the default
    rates = [throughput(PushSettings(), paths, n, args.repeats, mode="panda") for n in (1, 2)]
    print(
        f"\npanda mode at the default settings, episodes/s: 1 thread {rates[0]:6.1f}   "
        f"2 threads {rates[1]:6.1f}"
    )


if __name__ == "__main__":
    main()

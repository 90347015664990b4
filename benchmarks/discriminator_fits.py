"""Seconds of a run's discriminator fits, replayed from the same inputs and starting states.

    python benchmarks/discriminator_fits.py record fits.pt --task planar-reacher --start 150 --fits 16
    python benchmarks/discriminator_fits.py replay fits.pt --repeats 3

``record`` runs VIGOR with the task's packaged settings in-process and saves, for ``--fits`` iterations from
iteration ``--start`` on, the ensemble's state before its fit and the fit's expert and learner
descriptors. ``replay`` loads each state in turn, runs its fit, and prints the seconds of the whole set per
repeat and how many of the member-epochs the whole ensemble ran (``E`` members times the epochs of each
fit) had the member still training. Fits late in a run are the representative ones: there the members
stop at different epochs (early on they all run ``max_epochs``). To compare two versions of the code on
identical fits, replay one recording with each (``PYTHONPATH`` at a checkout of the other).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

from vigor.discriminator import training  # noqa: E402
from vigor.discriminator.training import DiscriminatorEnsemble  # noqa: E402
from vigor.runner import resolve_config, train  # noqa: E402
from vigor.runs import RunDirectory  # noqa: E402
from vigor.runtime import configure_threads, keep_freed_memory  # noqa: E402


def record(path: str, task: str, start: int, fits: int) -> None:
    config = resolve_config(task, "vigor", None, [], iterations=start + fits)
    saved: list[dict] = []
    fit = DiscriminatorEnsemble.fit

    def recording(self: DiscriminatorEnsemble, expert: torch.Tensor, learner: torch.Tensor) -> dict:
        if self.num_fits >= start:
            inputs = {"expert": torch.as_tensor(expert).clone(), "learner": torch.as_tensor(learner).clone()}
            saved.append({"state": self.state_dict(), **inputs})
        return fit(self, expert, learner)

    training.DiscriminatorEnsemble.fit = recording
    with tempfile.TemporaryDirectory() as directory:
        train(config, RunDirectory(directory))
    torch.save({"config": config.discriminator, "fits": saved}, path)
    print(f"{len(saved)} fits of {task} from iteration {start} saved to {path}")


def replay(path: str, repeats: int) -> None:
    recording = torch.load(path, map_location="cpu", weights_only=False)  # a recording made with a GPU too
    first = recording["fits"][0]
    T, F = first["expert"].shape[-2:]
    ensemble = DiscriminatorEnsemble(recording["config"], F, T, seed=0, device="cpu")
    max_epochs = recording["config"].max_epochs
    for _ in range(repeats):
        trained = whole = 0
        begin = time.perf_counter()
        for fit in recording["fits"]:
            ensemble.load_state_dict(fit["state"])
            ensemble.fit(fit["expert"], fit["learner"])
            # a member that stopped trained in its recorded epochs and the stopping one
            epochs = ensemble.member_metrics["epochs"]
            active = torch.where(epochs < max_epochs, epochs + 1, epochs)
            trained += int(active.sum())
            whole += int(active.max()) * ensemble.num_members
        seconds = time.perf_counter() - begin
        print(
            f"{len(recording['fits'])} fits: {seconds:.3f} s; members trained {trained} member-epochs of the "
            f"{whole} the whole ensemble ran; {torch.get_num_threads()} torch thread(s)"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    rec = commands.add_parser("record")
    rec.add_argument("path")
    rec.add_argument("--task", default="planar-reacher")
    rec.add_argument("--start", type=int, default=150)
    rec.add_argument("--fits", type=int, default=16)
    rep = commands.add_parser("replay")
    rep.add_argument("path")
    rep.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    configure_threads()
    keep_freed_memory()  # as the CLI does
    if args.command == "record":
        record(args.path, args.task, args.start, args.fits)
    else:
        replay(args.path, args.repeats)


if __name__ == "__main__":
    main()

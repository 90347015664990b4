"""The Panda Reacher task: ProMP, contexts, descriptors, metrics, the importer of the original data layout,
and a short training run through the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from vigor.cli import app
from vigor.demos.dataset import load_dataset, save_dataset
from vigor.demos.original import import_original
from vigor.errors import UserError
from vigor.runner import prepare, resolve_config
from vigor.tasks import get_task
from vigor.tasks.panda_reacher import TARGET_CENTRES, TARGET_RADIUS, PandaReacher
from vigor.tasks.panda_reacher.kinematics import NUM_LINK_POINTS, START_POSITION, grasp_target, link_origins


@pytest.fixture(scope="module")
def task() -> PandaReacher:
    return PandaReacher()


def _random_weights(n: int, seed: int = 0, scale: float = 0.5) -> np.ndarray:
    return scale * np.random.default_rng(seed).standard_normal((n, 48))


def test_promp_is_the_papers(task):
    promp = task.promp
    assert (promp.num_params, promp.num_dof, promp.num_steps) == (48, 6, 50)
    # zero weights stay at the start configuration for the whole movement (the 2 zero bases and the start)
    rollout = task.trajectories(np.zeros((1, 48)))
    np.testing.assert_allclose(rollout.numpy()[0], np.broadcast_to(START_POSITION, (50, 6)), atol=0, rtol=0)
    # the first free basis (centre 0.232) still weighs about 0.005 at z = 0: the first step moves
    # by ~0.005 per unit weight of that basis, the zero bases (centres 0.01, 0.12) carry the rest
    assert 0.001 < promp.basis[0, 0] < 0.01
    assert promp.basis.shape == (50, 8)


def test_contexts_lie_in_their_boxes(task):
    contexts = task.sample_contexts(2000, np.random.default_rng(0))
    assert contexts.shape == (2000, 6)
    offsets = contexts - TARGET_CENTRES
    assert np.abs(offsets).max() <= 0.1
    assert np.abs(offsets).max() > 0.099  # uniform over the whole box, not a narrower distribution
    assert np.abs(offsets.mean(0)).max() < 0.01


def test_geometric_descriptor_against_a_direct_computation(task):
    weights = _random_weights(16)
    contexts = task.sample_contexts(16, np.random.default_rng(1))
    joints = task.trajectories(weights).numpy()  # [N, T, 6]
    ee = grasp_target(torch.as_tensor(joints)).numpy()
    expected = np.zeros((16, 50, 4))
    expected[..., 0] = np.linalg.norm(ee - contexts[:, None, :3], axis=-1)
    expected[..., 1] = np.linalg.norm(ee - contexts[:, None, 3:], axis=-1)
    expected[:, 1:, 2] = (np.diff(joints, axis=1) ** 2).mean(-1)  # means over joints (planar: sums)
    expected[:, 2:, 3] = (np.diff(joints, n=2, axis=1) ** 2).mean(-1)
    np.testing.assert_allclose(task.descriptors(joints, contexts).numpy(), expected, rtol=0, atol=1e-12)
    # the fused hot path (ProMP rollout straight into joint-major FK) gives the same, in float64 ...
    np.testing.assert_allclose(task.rollout(weights, contexts).numpy(), expected, rtol=0, atol=1e-12)
    # ... and in the float32 the discriminators see, to float32 rounding
    fast = task.rollout(torch.as_tensor(weights, dtype=torch.float32), torch.as_tensor(contexts).float())
    assert fast.dtype == torch.float32
    np.testing.assert_allclose(fast.numpy(), expected, rtol=0, atol=2e-5)


def test_other_descriptor_variants(task):
    weights = _random_weights(4, seed=2)
    contexts = task.sample_contexts(4, np.random.default_rng(2))
    joints = task.trajectories(weights)
    angles = get_task("panda-reacher", "angles").descriptors(joints, contexts)
    assert angles.shape == (4, 50, 12)
    np.testing.assert_array_equal(angles[..., :6].numpy(), joints.numpy())
    np.testing.assert_array_equal(angles[:, 7, 6:].numpy(), contexts)
    jointwise = get_task("panda-reacher", "jointwise").descriptors(joints, contexts)
    L = NUM_LINK_POINTS
    assert jointwise.shape == (4, 50, 2 * L + 12)
    points = link_origins(joints).numpy()  # [N, T, L, 3]
    distance_2 = np.linalg.norm(points - contexts[:, None, None, 3:], axis=-1)
    np.testing.assert_allclose(jointwise[..., 1 : 2 * L : 2].numpy(), distance_2, atol=1e-12)
    velocity = np.diff(joints.numpy(), axis=1) ** 2
    np.testing.assert_allclose(jointwise[:, 1:, 2 * L : 2 * L + 6].numpy(), velocity, atol=1e-15)
    assert get_task("panda-reacher", "jointwise").num_features == 2 * L + 12


def test_metrics_on_known_geometry(task):
    """Targets placed at known offsets from a trajectory's own grasp-target path."""
    joints = task.trajectories(_random_weights(1, seed=3))
    ee = grasp_target(joints).numpy()[0]
    direction = np.array([0.6, 0.0, 0.8])  # a unit vector
    inside = np.concatenate([ee[20] + 0.03 * direction, ee[-1] + 0.04 * direction])[None]
    metrics = task.metrics(joints, inside)
    assert metrics["success_rate"].item() == 1.0
    assert metrics["distance_to_boundary"].item() == 0.0
    assert metrics["distance_to_center"].item() <= 0.07 + 1e-12
    # target 2 counts only at the last step: 0.08 from it is 0.03 beyond the sphere's boundary
    outside = np.concatenate([ee[20] + 0.03 * direction, ee[-1] + 0.08 * direction])[None]
    metrics = task.metrics(joints, outside)
    assert metrics["success_rate"].item() == 0.0
    assert metrics["distance_to_boundary"].item() == pytest.approx(0.08 - TARGET_RADIUS, abs=1e-12)
    # reaching target 2 early (not at the end) does not count
    early = np.concatenate([ee[-1] + 0.03 * direction, ee[10] + 0.01 * direction])[None]
    far = np.linalg.norm(ee[-1] - early[0, 3:])
    if far > TARGET_RADIUS:
        assert task.metrics(joints, early)["success_rate"].item() == 0.0
    np.testing.assert_allclose(
        metrics["velocity_penalty"].numpy(), (np.diff(joints.numpy(), axis=1) ** 2).mean((1, 2)), rtol=1e-12
    )


# ------------------------------------------------------------------------------- original data importer
def _write_original_folder(
    root, task, num_contexts=101, num_demo_contexts=6, num_demos=10, seed=0, start=START_POSITION
):
    """A folder in the original repository's Panda layout, its derived arrays computed by the task with
    its rollouts starting at ``start``."""
    task = task.with_start(start)
    folder = root / "promp_fits"
    folder.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    contexts = task.sample_contexts(num_contexts, rng)
    weights = 0.5 * rng.standard_normal((num_demo_contexts, num_demos, 48))
    joints = task.trajectories(weights.reshape(-1, 48)).numpy()
    demo_contexts = np.repeat(contexts[:num_demo_contexts], num_demos, axis=0)
    cartesian = task.end_effector_path(joints).numpy()
    geometric = task.descriptors(joints, demo_contexts).numpy()
    shape = (num_demo_contexts, num_demos, 50)
    np.save(folder / "contexts.npy", contexts.reshape(num_contexts, 2, 3))
    np.save(folder / "start_position.npy", np.asarray(start))
    np.savez(folder / "promp_weights.npz", weights)
    np.savez(folder / "joint.npz", joints.reshape(*shape, 6))
    np.savez(folder / "cartesian.npz", cartesian.reshape(*shape, 3))
    np.savez(folder / "geometric.npz", geometric.reshape(*shape, 4))
    return contexts, weights


def test_import_original_round_trip(tmp_path, task):
    contexts, weights = _write_original_folder(tmp_path, task)
    dataset = import_original(tmp_path, task)
    np.testing.assert_array_equal(dataset.contexts, contexts)
    np.testing.assert_array_equal(dataset.weights, weights)
    np.testing.assert_array_equal(dataset.demo_context_ids, np.arange(6))
    assert dataset.trajectories.shape == (6, 10, 50, 6)
    assert dataset.descriptors.shape == (6, 10, 50, 4)
    out = tmp_path / "panda.npz"
    result = CliRunner().invoke(
        app, ["demos", "import-original", str(tmp_path), "--task", "panda-reacher", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    shown = CliRunner().invoke(app, ["demos", "show", str(out), "--plot", str(tmp_path / "demos.png")])
    assert shown.exit_code == 0, shown.output
    assert (tmp_path / "demos.png").is_file()


def test_the_dataset_keeps_the_folders_start_configuration(tmp_path, task):
    """The original data's start is the task default's unrounded value: a start a few micro-radians off
    imports, reproduces the stored rollouts to 1e-9 and is the start of every rollout of a run on it."""
    start = np.asarray(START_POSITION) + np.array([1.3e-6, -4.8e-6, 2e-6, 0.0, -3e-6, 4.1e-6])
    _write_original_folder(tmp_path, task, num_contexts=12, start=start)
    dataset = import_original(tmp_path, task)
    np.testing.assert_array_equal(dataset.start_position, start)
    stored = np.load(tmp_path / "promp_fits" / "joint.npz")["arr_0"]
    assert np.abs(dataset.trajectories - stored).max() <= 1e-9
    file = tmp_path / "panda.npz"
    save_dataset(dataset, file)
    np.testing.assert_array_equal(load_dataset(file, task).start_position, start)
    config = resolve_config("panda-reacher", "vigor", overrides=[f"data.demos={file}"])
    run_task, data = prepare(config)
    np.testing.assert_array_equal(run_task.promp.start_position, start)
    rollout = run_task.trajectories(torch.as_tensor(data.expert_weights[0])).numpy()
    np.testing.assert_allclose(rollout, data.expert_trajectories[0], rtol=0, atol=1e-12)
    assert np.abs(rollout - task.trajectories(torch.as_tensor(data.expert_weights[0])).numpy()).max() > 1e-7


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda f: (f / "geometric.npz").unlink(), "geometric.npz: not found"),
        (lambda f: np.savez(f / "joint.npz", np.zeros((6, 10, 50, 7))), "joint.npz: has shape"),
        (lambda f: np.save(f / "contexts.npy", np.zeros((101, 6))), "contexts.npy: has shape"),
        (
            lambda f: np.save(f / "start_position.npy", np.zeros(6)),
            "promp_weights.npz: the task's ProMP rollout",
        ),
        (lambda f: np.save(f / "start_position.npy", np.zeros(5)), "start_position.npy: has shape"),
        (
            lambda f: np.savez(f / "cartesian.npz", np.load(f / "cartesian.npz")["arr_0"] + 1e-3),
            "cartesian.npz: differs from the project's grasp-target path",
        ),
        (
            lambda f: np.savez(f / "promp_weights.npz", np.load(f / "promp_weights.npz")["arr_0"] * 1.01),
            "promp_weights.npz: the task's ProMP rollout",
        ),
    ],
)
def test_import_original_rejects_malformed_folders(tmp_path, task, damage, message):
    _write_original_folder(tmp_path, task, num_contexts=12, num_demo_contexts=2, num_demos=3)
    damage(tmp_path / "promp_fits")
    with pytest.raises(UserError, match=message.replace("(", r"\(")):
        import_original(tmp_path, task)
    result = CliRunner().invoke(
        app,
        ["demos", "import-original", str(tmp_path), "--task", "panda-reacher", "--out", str(tmp_path / "x")],
    )
    assert result.exit_code == 2
    assert len(result.output.strip().splitlines()) == 1
    assert message.split(":")[0] in result.output


# ------------------------------------------------------------------------------------------ training
def test_short_training_run_writes_a_run_directory(tmp_path):
    out = tmp_path / "run"
    result = CliRunner().invoke(
        app,
        [
            "train", "panda-reacher", "--iterations", "2", "--out", str(out),
            "--set", "policy.samples_per_component=1300", "--set", "evaluation.samples_per_component=8",
            "--set", "discriminator.max_epochs=3", "--set", "policy.num_components=2",
            "--set", "data.num_train_contexts=3", "--set", "data.num_test_contexts=2",
        ],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["task"] == "panda-reacher"
    assert summary["expert"]["success_rate"] == 1.0
    for split in ("train", "test"):
        assert 0.0 <= summary[split]["success_rate"] <= 1.0
        assert len(summary[split]["success_rate_per_component"]) == 2
    for name in ("test_policies.png", "test_target_distances.png", "learning_curves.png"):
        assert (out / "plots" / name).is_file()

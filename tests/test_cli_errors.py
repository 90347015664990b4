"""Bad input gives one line naming the file or option and exit status 2 (no traceback)."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vigor import interrupts
from vigor.demos.builtin import builtin_dataset
from vigor.demos.dataset import save_dataset
from vigor.errors import UserError
from vigor.methods import method_class
from vigor.methods.driver import check_checkpoint
from vigor.runner import prepare
from vigor.runs import RunDirectory
from vigor.settings import read_run_config
from vigor.tasks import get_task


def vigor(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "vigor.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def assert_one_line_error(result: subprocess.CompletedProcess, *fragments: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.fixture(scope="module")
def small_dataset():
    return builtin_dataset(
        get_task("planar-reacher"), num_contexts=20, num_demo_contexts=6, demos_per_context=5
    )


def write_variant(path: Path, dataset, **changes) -> Path:
    arrays = {
        "task": np.array(dataset.task),
        "contexts": dataset.contexts,
        "demo_context_ids": dataset.demo_context_ids,
        "weights": dataset.weights,
        "trajectories": dataset.trajectories,
        "descriptors": dataset.descriptors,
        "source": np.array(dataset.source),
        "format_version": np.array(1),
    }
    arrays.update(changes)
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return path


def test_missing_demo_file(tmp_path):
    assert_one_line_error(vigor("train", "planar-reacher", "--demos", "nope.npz", cwd=tmp_path), "nope.npz")


def test_truncated_demo_file(tmp_path, small_dataset):
    save_dataset(small_dataset, tmp_path / "good.npz")
    data = (tmp_path / "good.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    assert_one_line_error(vigor("train", "planar-reacher", "--demos", "cut.npz", cwd=tmp_path), "cut.npz")


def test_not_an_npz_file(tmp_path):
    (tmp_path / "text.npz").write_text("hello, not numpy\n")
    assert_one_line_error(vigor("train", "planar-reacher", "--demos", "text.npz", cwd=tmp_path), "text.npz")


def test_wrong_shapes(tmp_path, small_dataset):
    write_variant(tmp_path / "shape.npz", small_dataset, trajectories=small_dataset.trajectories[..., :4])
    assert_one_line_error(
        vigor("train", "planar-reacher", "--demos", "shape.npz", cwd=tmp_path), "shape.npz", "trajectories"
    )


def test_nan_values(tmp_path, small_dataset):
    weights = small_dataset.weights.copy()
    weights[0, 0, 3] = np.nan
    write_variant(tmp_path / "nan.npz", small_dataset, weights=weights)
    assert_one_line_error(
        vigor("train", "planar-reacher", "--demos", "nan.npz", cwd=tmp_path), "nan.npz", "NaN"
    )


@pytest.mark.parametrize("row", ["demo-context", "other-context"])
def test_a_context_far_outside_the_task_is_refused(tmp_path, small_dataset, row):
    """A context of 1e300 trained with exit status 0, overflow warnings on stderr (issue 24)."""
    contexts = small_dataset.contexts.copy()
    others = np.setdiff1d(np.arange(len(contexts)), small_dataset.demo_context_ids)
    contexts[small_dataset.demo_context_ids[0] if row == "demo-context" else others[0], 0] = 1e300
    write_variant(tmp_path / "far.npz", small_dataset, contexts=contexts)
    result = vigor("train", "planar-reacher", "--demos", "far.npz", "--iterations", "1", "--out", "run",
                   cwd=tmp_path)  # fmt: skip
    assert_one_line_error(result, "far.npz", "contexts", "outside planar-reacher's bound")
    assert not (tmp_path / "run" / "metrics.csv").exists()


def test_dataset_of_another_task(tmp_path, small_dataset):
    write_variant(tmp_path / "other.npz", small_dataset, task=np.array("panda-reacher"))
    assert_one_line_error(
        vigor("train", "planar-reacher", "--demos", "other.npz", cwd=tmp_path), "other.npz", "panda-reacher"
    )


def test_unknown_set_key(tmp_path):
    assert_one_line_error(
        vigor("train", "planar-reacher", "--set", "policy.num_componentz=3", cwd=tmp_path),
        "policy.num_componentz",
    )


def test_bad_set_value_and_unknown_task(tmp_path):
    assert_one_line_error(
        vigor("train", "planar-reacher", "--set", "policy.kl_bound=abc", cwd=tmp_path), "policy.kl_bound"
    )
    assert_one_line_error(vigor("train", "no-such-task", cwd=tmp_path), "no-such-task")


def test_missing_config_file_and_run_dir(tmp_path):
    assert_one_line_error(
        vigor("train", "planar-reacher", "--config", "nope.yaml", cwd=tmp_path), "nope.yaml"
    )
    assert_one_line_error(vigor("evaluate", "no_run", cwd=tmp_path), "no_run")
    assert_one_line_error(vigor("demos", "show", "missing.npz", cwd=tmp_path), "missing.npz")


def test_existing_run_directory_is_not_overwritten(tmp_path):
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    assert_one_line_error(vigor("train", "planar-reacher", "--out", "run", cwd=tmp_path), "run", "--resume")


@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("small-run")
    result = vigor(
        "train", "planar-reacher", "--iterations", "2", "--set", "evaluation.samples_per_component=4",
        "--out", "run", cwd=root,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    return root / "run"


def _block(run: Path, case: str) -> tuple[Path, tuple[str, ...]]:
    """Put a folder or a file where ``case`` says the run writes the other; returns it and the command."""
    resume = ("train", "--resume", str(run), "--iterations", "3")
    if case == "lock-is-a-folder":
        (run / ".lock").unlink(missing_ok=True)
        (run / ".lock").mkdir()
        return run / ".lock", resume
    if case == "plots-is-a-file":
        shutil.rmtree(run / "plots")
        (run / "plots").write_text("x")
        return run / "plots", ("plot", str(run))
    if case == "a-plot-is-a-folder":
        (run / "plots" / "learning_curves.png").unlink()
        (run / "plots" / "learning_curves.png").mkdir()
        return run / "plots" / "learning_curves.png", ("plot", str(run))
    # no checkpoint yet, and a file named checkpoints: the first iteration runs, its checkpoint cannot
    shutil.rmtree(run / "checkpoints")
    (run / "summary.json").unlink()
    (run / "checkpoints").write_text("x")
    return run / "checkpoints", resume


@pytest.mark.parametrize(
    "case", ["lock-is-a-folder", "plots-is-a-file", "a-plot-is-a-folder", "checkpoints-is-a-file"]
)
def test_a_file_or_folder_in_the_way_of_a_runs_output_is_one_line(tmp_path, small_run, case):
    run = tmp_path / "run"
    shutil.copytree(small_run, run)
    blocked, command = _block(run, case)
    result = vigor(*command, cwd=tmp_path)
    # a run without a checkpoint says so on a note line before it starts
    result.stderr = "\n".join(line for line in result.stderr.splitlines() if not line.startswith("note: "))
    assert_one_line_error(result, f"{blocked}: cannot write (")


@pytest.mark.parametrize("plot", ["demos.xyz", "no-folder/demos.png", "a-folder.png"])
def test_demos_show_into_a_place_it_cannot_write_is_one_line(tmp_path, small_dataset, plot):
    save_dataset(small_dataset, tmp_path / "d.npz")
    (tmp_path / "a-folder.png").mkdir()
    result = vigor("demos", "show", "d.npz", "--plot", plot, cwd=tmp_path)
    assert_one_line_error(result, f"{plot}: cannot write")
    if plot.endswith(".xyz"):  # an unknown format is refused before the work: nothing on stdout
        assert result.stdout == ""


@pytest.mark.parametrize("samples", ["0", "-1", "100000000"])
def test_evaluate_samples_are_checked_like_the_setting(tmp_path, small_run, samples):
    assert_one_line_error(
        vigor("evaluate", str(small_run), "--samples", samples, cwd=tmp_path),
        "--samples",
        "evaluation.samples_per_component",
    )


def test_evaluate_with_more_samples_than_memory_allows_is_one_line(tmp_path, small_run):
    """100,000 samples per component are inside the setting's range, but evaluating them at once needs
    about 34 GB on the Planar Reacher: refused by the same memory check as a run, before any work."""
    result = subprocess.run(
        [sys.executable, "-m", "vigor.cli", "evaluate", str(small_run), "--samples", "100000"],
        capture_output=True, text=True, cwd=tmp_path, timeout=120,
        env={**os.environ, "VIGOR_MAX_MEMORY_GIB": "4"},
    )  # fmt: skip
    assert_one_line_error(result, "planar-reacher/vigor", "GiB")


@pytest.mark.parametrize(
    "option", [["--set", "seed=3"], ["--seed", "3"], ["--seed", "0"], ["--demos", "x.npz"],
               ["--out", "elsewhere"], ["--config", "c.yaml"]],
    ids=lambda option: " ".join(option),
)  # fmt: skip
def test_resume_refuses_what_cannot_change(tmp_path, small_run, option):
    (tmp_path / "c.yaml").write_text("seed: 3\n")
    result = vigor("train", "--resume", str(small_run), *option, cwd=tmp_path)
    assert_one_line_error(result, option[0], "cannot change a run on resume")


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--method", ""], "--method: empty"),
        (["--demos", ""], "--demos: empty"),
        (["--out", ""], "--out: empty"),
        (["--out", "a-file"], "is a file, not a run directory"),
        (["--out", "a-file/run"], "cannot create the run directory"),
    ],
    ids=["method", "demos", "out", "out-file", "out-impossible"],
)
def test_empty_and_impossible_train_options(tmp_path, args, fragment):
    (tmp_path / "a-file").write_text("not a directory")
    result = vigor("train", "planar-reacher", "--iterations", "1", *args, cwd=tmp_path)
    assert_one_line_error(result, fragment)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]  # nothing written


@pytest.mark.parametrize(
    ("settings", "fragment"),
    [
        (["gail.discriminator_batch_size=100000"], "gail.discriminator_batch_size=100000: must be at most"),
        (["gail.policy_batch_size=1"], "must be in [2"),
        (["gail.n_steps=1", "gail.num_envs=1"], "must hold 2 or more steps"),
    ],
    ids=["discriminator-batch", "policy-batch", "rollout"],
)
def test_gail_settings_its_libraries_would_refuse_are_one_line(tmp_path, settings, fragment):
    """imitation raises a ValueError for a discriminator batch larger than the expert data, SB3's PPO an
    AssertionError for a minibatch or a rollout of one step: refused first, in one line."""
    args = [item for setting in settings for item in ("--set", setting)]
    result = vigor("train", "planar-reacher", "--method", "gail", *args, "--out", "run", cwd=tmp_path)
    assert_one_line_error(result, fragment)


@pytest.mark.parametrize(
    ("args", "omp", "fragment"),
    [
        (["--threads", "0"], "", "--threads 0"),
        ([], "many", "OMP_NUM_THREADS='many'"),
        ([], "0", "OMP_NUM_THREADS"),
    ],
    ids=["option", "variable", "variable-zero"],
)
def test_bad_thread_counts_are_one_line(tmp_path, args, omp, fragment):
    result = subprocess.run(
        [sys.executable, "-m", "vigor.cli", "train", "planar-reacher", "--iterations", "1", *args],
        capture_output=True, text=True, cwd=tmp_path, timeout=120, env={**os.environ, "OMP_NUM_THREADS": omp},
    )  # fmt: skip
    assert_one_line_error(result, fragment)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "args",
    [["--seed", "-1"], ["--contexts", "100000000"], ["--demos", "100000000"]],
    ids=["seed", "contexts", "demos"],
)
def test_demos_generate_checks_its_counts_and_seed(tmp_path, args):
    result = vigor("demos", "generate", "planar-reacher", "--out", "x.npz", *args, cwd=tmp_path)
    assert_one_line_error(result, args[0])
    assert not (tmp_path / "x.npz").exists()


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("seed: 1\nseed: 2\n", "the key 'seed' appears twice"),
        ("demos: " + "x" * 500_000 + "\n", "longer than"),
    ],
    ids=["duplicate-key", "long-value"],
)
def test_config_yaml_refuses_duplicate_keys_and_huge_values(tmp_path, text, fragment):
    (tmp_path / "c.yaml").write_text(text)
    result = vigor("train", "planar-reacher", "--config", "c.yaml", cwd=tmp_path)
    assert_one_line_error(result, "c.yaml", fragment)


def test_progress_reaches_a_log_file_while_the_run_runs(tmp_path):
    """With stderr a file (a Slurm log, ``2> log``), progress is plain lines written as the run goes, not
    a live bar that reaches the file only at the end."""
    log = tmp_path / "log"
    command = [sys.executable, "-m", "vigor.cli", "train", "planar-reacher", "--iterations", "6",
               "--set", "evaluation.samples_per_component=4", "--out", "run"]  # fmt: skip
    env = {**os.environ, "VIGOR_PROGRESS_INTERVAL_S": "1"}
    with log.open("w") as stderr:
        process = subprocess.Popen(command, stderr=stderr, stdout=subprocess.DEVNULL, cwd=tmp_path, env=env)
        seen_while_running = False
        while process.poll() is None:
            if "progress: vigor planar-reacher" in log.read_text():
                seen_while_running = True
                break
            time.sleep(0.2)
        assert process.wait(timeout=300) == 0, log.read_text()
    assert seen_while_running, log.read_text()
    lines = [line for line in log.read_text().splitlines() if line.startswith("progress:")]
    assert lines[-1].startswith("progress: vigor planar-reacher 6/6 iterations, elapsed ")
    assert "remaining 0:00:00" in lines[-1] and "\x1b" not in log.read_text()  # no terminal codes


@pytest.mark.parametrize("delay", [0.15, 0.5, 1.0, 2.0, 4.0])
def test_ctrl_c_at_any_moment_is_one_line(tmp_path, delay):
    """Ctrl-C while the command line is imported, during start-up (the library's imports, reading, setting
    up) or in a run: one ``stopped:`` line, exit status 130 (vigor.interrupts)."""
    import signal

    command = [sys.executable, "-m", "vigor", "train", "planar-reacher", "--iterations", "50", "--out", "r"]
    process = subprocess.Popen(
        command, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, cwd=tmp_path, text=True
    )
    time.sleep(delay)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=300)
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert process.returncode == 130, stderr
    assert len(lines) == 1 and lines[0].startswith("stopped:"), stderr


def test_ctrl_c_inside_an_import_ends_at_once_and_a_swallowed_one_still_stops(tmp_path):
    """In the import system the handler ends the process itself (an exception raised there can abort a C
    extension's initialisation or be swallowed); a KeyboardInterrupt swallowed elsewhere (a ``__del__``)
    still stops the command where it next asks."""
    (tmp_path / "slow_module.py").write_text("import os, signal\nos.kill(os.getpid(), signal.SIGINT)\n")
    program = (
        "import sys; from vigor import interrupts; interrupts.install()\n"
        "import slow_module\n"
        "print('went on', file=sys.stderr)\n"
    )
    result = subprocess.run([sys.executable, "-c", program], cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode == 130 and result.stderr == interrupts.INTERRUPTED + "\n", result.stderr
    program = (
        "import gc, os, signal, sys; from vigor import interrupts; interrupts.install()\n"
        "class Swallows:\n"
        "    def __del__(self):\n"
        "        os.kill(os.getpid(), signal.SIGINT)\n"
        "Swallows(); gc.collect()\n"
        "print('went on', interrupts.interrupted(), file=sys.stderr)\n"
        "from vigor.runtime import stop_at_safe_points\n"
        "try:\n"
        "    with stop_at_safe_points():\n"
        "        print('ran', file=sys.stderr)\n"
        "except KeyboardInterrupt:\n"
        "    print('stopped before the run', file=sys.stderr)\n"
    )
    result = subprocess.run([sys.executable, "-c", program], cwd=tmp_path, capture_output=True, text=True)
    assert "went on True" in result.stderr and "stopped before the run" in result.stderr, result.stderr
    assert "ran" not in result.stderr.replace("stopped before the run", "")


def test_ctrl_c_escaping_code_run_from_a_string_still_exits_130(tmp_path):
    """A KeyboardInterrupt that leaves ``eval``'d code (typer evaluates the command line's annotations that
    way) sets CPython's own flag that ends the interpreter by SIGINT at exit, even after the command
    caught it: the program's entry point ends an interrupted command itself (vigor.interrupts)."""
    command_line = (
        "import sys, vigor.cli\n"
        "from vigor import interrupts\n"
        "def command_line():\n"
        "    try:\n"
        '        eval(\'__import__("os").kill(__import__("os").getpid(), 2) or sum(range(10**6))\')\n'
        "    except KeyboardInterrupt:\n"
        "        interrupts.report()\n"
        "        raise SystemExit(interrupts.EXIT_STATUS) from None\n"
        "vigor.cli.main = command_line\n"
    )
    # run as modules (``python -m``, like the console script): with ``-c`` CPython exits on SystemExit
    # before it reads the flag
    (tmp_path / "plain.py").write_text(command_line + "interrupts.install()\ncommand_line()\n")
    (tmp_path / "entry.py").write_text(command_line + "from vigor.__main__ import main\nmain()\n")
    for module, status in (("plain", -2), ("entry", 130)):
        result = subprocess.run([sys.executable, "-m", module], cwd=tmp_path, capture_output=True, text=True)
        assert result.returncode == status and result.stderr == interrupts.INTERRUPTED + "\n", result


def test_control_characters_in_an_echoed_value_are_escaped(tmp_path):
    result = vigor("train", "planar-reacher", "--demos", "\x1b[31mred\u202e.npz", cwd=tmp_path)
    assert_one_line_error(result, "\\x1b[31mred\\u202e.npz")
    assert "\x1b" not in result.stderr and "\u202e" not in result.stderr


def test_evaluate_and_plot_refuse_a_checkpoint_before_any_iteration(tmp_path, small_run):
    """EM+D-REX checkpoints when its reward learning ends, at iteration 0: a run killed during its first
    iteration has no policies to evaluate (evaluating "iteration -1" was a traceback)."""
    run = tmp_path / "run"
    shutil.copytree(small_run, run)
    from vigor.runs import RunDirectory

    directory = RunDirectory(run)
    state = directory.load_checkpoint()
    directory.save_checkpoint({**state, "iteration": 0})
    for command in ("evaluate", "plot"):
        assert_one_line_error(vigor(command, str(run), cwd=tmp_path), "no checkpoint after an iteration")


def test_a_resume_that_lengthens_a_run_records_its_new_length(tmp_path, small_run):
    """`--resume --iterations N` writes N into config.yaml, so the plain `--resume` a stopped run suggests
    continues to N, not to the old length (a path with brackets prints as typed, no rich markup)."""
    run = tmp_path / "run[1]"
    shutil.copytree(small_run, run)
    result = vigor("train", "--resume", str(run), "--iterations", "3", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert f"run directory: {run}" in result.stderr
    assert "\niterations: 3\n" in (run / "config.yaml").read_text()
    assert len((run / "metrics.csv").read_text().splitlines()) == 1 + 3


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["train", "planar-reacher", "--method", "bc-t", "--iterations", "5"], "bc-t trains for bc.epochs"),
        (["sweep", "figure6", "--partition", "gpu", "--dry-run"], "--partition: a Slurm option"),
        (["sweep", "figure6", "--launcher", "slurm", "--jobs", "2", "--dry-run"], "--jobs: a local option"),
    ],
    ids=["iterations-of-bc", "slurm-option-locally", "jobs-on-slurm"],
)
def test_options_a_command_would_ignore_are_one_line(tmp_path, args, fragment):
    assert_one_line_error(vigor(*args, cwd=tmp_path), fragment)
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_a_bad_progress_interval_is_one_line_of_the_run_not_of_help(tmp_path):
    env = {**os.environ, "VIGOR_PROGRESS_INTERVAL_S": "abc"}
    run = subprocess.run(
        [sys.executable, "-m", "vigor.cli", "--help"], capture_output=True, text=True, env=env, timeout=60
    )
    assert run.returncode == 0, run.stderr
    train = subprocess.run(
        [sys.executable, "-m", "vigor.cli", "train", "planar-reacher", "--iterations", "1", "--out", "r"],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120,
    )  # fmt: skip
    assert_one_line_error(train, "VIGOR_PROGRESS_INTERVAL_S='abc'")
    assert list(tmp_path.iterdir()) == []  # the run directory made for it went again


@pytest.mark.parametrize("made", [False, True], ids=["new", "existing-empty"])
def test_a_refused_run_leaves_no_directory_it_made(tmp_path, made):
    """A run refused after its directory was made (the split asks for more contexts than the data has)
    removes the directory again, and keeps one the user made."""
    if made:
        (tmp_path / "r").mkdir()
    args = ["--set", "data.num_train_contexts=1000", "--out"]
    assert_one_line_error(vigor("train", "planar-reacher", *args, "r", cwd=tmp_path), "asks for more")
    assert [p.name for p in tmp_path.iterdir()] == (["r"] if made else [])
    assert_one_line_error(vigor("train", "planar-reacher", *args, "r/new/run", cwd=tmp_path), "asks for more")
    assert [p.name for p in tmp_path.iterdir()] == (["r"] if made else [])  # nor the folders above it
    assert not made or list((tmp_path / "r").iterdir()) == []


def test_a_relative_demos_file_is_recorded_absolute(tmp_path, small_dataset):
    """resume, evaluate and plot may run in another directory than the training did."""
    save_dataset(small_dataset, tmp_path / "mine.npz")
    args = ["--demos", "mine.npz", "--iterations", "1", "--set", "evaluation.samples_per_component=4"]
    result = vigor("train", "planar-reacher", *args, "--out", "run", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert f"demos: {tmp_path / 'mine.npz'}\n" in (tmp_path / "run" / "config.yaml").read_text()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    assert vigor("evaluate", str(tmp_path / "run"), "--samples", "4", cwd=elsewhere).returncode == 0


def test_a_dataset_regenerated_under_the_runs_file_name_is_refused(tmp_path, small_dataset):
    """A checkpoint's policies belong to the contexts of its split, in order: a file rewritten with other
    demonstrations (another seed) at the same path would pass every shape check, so the checkpoint
    records the digest of its split and demonstrations, and resume, evaluate and plot compare it."""
    save_dataset(small_dataset, tmp_path / "mine.npz")
    args = ["--demos", "mine.npz", "--iterations", "1", "--set", "evaluation.samples_per_component=4"]
    assert vigor("train", "planar-reacher", *args, "--out", "run", cwd=tmp_path).returncode == 0
    other = builtin_dataset(
        get_task("planar-reacher"), num_contexts=20, num_demo_contexts=6, demos_per_context=5, seed=7
    )
    recorded = (tmp_path / "run" / "config.yaml").read_text()
    save_dataset(other, tmp_path / "mine.npz")
    for command in (["train", "--resume", "run", "--iterations", "2"], ["evaluate", "run"]):
        assert_one_line_error(vigor(*command, cwd=tmp_path), "was made from other demonstrations")
    assert (tmp_path / "run" / "config.yaml").read_text() == recorded  # the refused resume changed nothing


def test_a_checkpoint_from_before_the_data_digest_resumes_unless_its_split_is_redrawn(
    tmp_path, small_dataset
):
    """A checkpoint written before checkpoints recorded ``data.digest`` resumes on its settings alone,
    except where the split is now a balanced redraw of the seed's plain draw (``ExperimentData.rebalanced``,
    the Box Pusher's strata), which its run did not have."""
    save_dataset(small_dataset, tmp_path / "mine.npz")
    args = ["--demos", "mine.npz", "--iterations", "1", "--set", "evaluation.samples_per_component=4"]
    assert vigor("train", "planar-reacher", *args, "--out", "run", cwd=tmp_path).returncode == 0
    run = RunDirectory(tmp_path / "run")
    state = run.load_checkpoint()
    del state["made_from"]["data.digest"]
    run.save_checkpoint(state)
    config = read_run_config(run)
    task, data = prepare(config)
    check_checkpoint(run, method_class(config.method)(config, task, data), run.load_checkpoint())
    redrawn = method_class(config.method)(config, task, dataclasses.replace(data, rebalanced=True))
    with pytest.raises(UserError, match="predates the balanced train contexts") as error:
        check_checkpoint(run, redrawn, run.load_checkpoint())
    assert "\n" not in str(error.value)
    assert vigor("train", "--resume", "run", "--iterations", "2", cwd=tmp_path).returncode == 0

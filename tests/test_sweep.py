"""`planner sweep`: the same trials from 1 worker, 2 workers and Ray; retries after a killed worker;
Ctrl-C and --resume; bad specs refused before anything runs; the report."""

from __future__ import annotations

import dataclasses
import itertools
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from test_fly import default_sigint

from planner.cli import main
from planner.experiments.sweep import (
    RAY_MISSING,
    SpecError,
    expand_trials,
    load_spec,
    read_results,
    report,
    run_sweep,
    spec_from_dict,
    spec_hash,
)
from planner.learning.dqn import DQNConfig, DQNPolicy
from planner.learning.presets import preset_config
from planner.learning.train import train
from planner.policies.base import run_episode
from planner.policies.baselines import DistancePolicy, RandomWalkPolicy
from planner.policies.evaluate import evaluate
from twin.model import Model
from twin.scenario import PRESETS

# Two scenarios with known optima (paper-1-y5: 14, paper-2: 82), two seeds, two learning rates:
# eight trials of a few thousand steps.
BASE = {
    "name": "base",
    "scenarios": ["paper-1-y5", "paper-2"],
    "seeds": [0, 1],
    "policies": ["dqn", "distance", "random"],
    "episodes": {"random": 20},
    "train": {"steps": 2048, "grid": {"learning_rate": [3.0e-3, 1.0e-3]}},
}
RANDOM_EPISODES = 20
DEADLINE_S = 120.0


def write_spec(folder: Path, data: dict, name: str = "spec.yaml") -> Path:
    path = folder / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def per_trial(rows: list[dict]) -> dict[str, tuple]:
    """What must not depend on where a trial ran: its G of every policy, steps and bound."""
    return {
        row["key"]: (
            row["scenario"],
            row["seed"],
            row["hyperparameters"],
            row["sum_aoi"],
            row["env_steps"],
            row["gradient_steps"],
            row["bound"],
            row["bound_method"],
            row["status"],
        )
        for row in rows
    }


def stored_done(out: Path) -> int:
    """Trials stored as done; 0 before the database has its tables."""
    try:
        return sum(status == "done" for status, _, _ in stored_rows(out).values())
    except sqlite3.OperationalError:
        return 0


def stored_rows(out: Path) -> dict[str, tuple]:
    with sqlite3.connect(out / "sweep.db", timeout=30) as connection:
        return {
            key: (status, started, finished)
            for key, status, started, finished in connection.execute(
                "SELECT key, status, started, finished FROM trials"
            )
        }


def wait_for(condition, what: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"gave up waiting for {what}")
        time.sleep(0.05)


def sweep_process(*argv) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "planner.cli", "sweep", *map(str, argv)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )


@pytest.fixture(scope="module")
def serial(tmp_path_factory) -> Path:
    """BASE swept once on one worker."""
    out = tmp_path_factory.mktemp("serial") / "sweep"
    result = run_sweep(spec_from_dict(BASE), out, workers=1, progress=False)
    assert (result.done, result.failed, result.skipped) == (8, 0, 0)
    return out


def test_two_workers_store_the_results_of_one(serial, tmp_path):
    result = run_sweep(spec_from_dict(BASE), tmp_path / "two", workers=2, progress=False)
    assert (result.done, result.failed) == (8, 0)
    assert per_trial(read_results(tmp_path / "two")) == per_trial(read_results(serial))


def test_ray_tasks_store_the_results_of_the_pool(serial, tmp_path):
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        result = run_sweep(spec_from_dict(BASE), tmp_path / "ray", ray_address="local", progress=False)
        assert ray.is_initialized()  # the test's session: used, not shut down
    finally:
        ray.shutdown()
    assert (result.done, result.failed) == (8, 0)
    assert per_trial(read_results(tmp_path / "ray")) == per_trial(read_results(serial))


def test_a_trial_stores_what_train_and_evaluate_give(serial):
    row = next(
        r
        for r in read_results(serial)
        if r["scenario"] == "paper-2" and r["seed"] == 1 and r["hyperparameters"] == {"learning_rate": 1.0e-3}
    )
    scenario = PRESETS["paper-2"]
    model = Model(scenario)
    config = dataclasses.replace(preset_config("default", scenario), learning_rate=1.0e-3)
    direct = train(
        scenario,
        steps=2048,
        seed=1,
        out_dir=serial.parent / "direct",
        progress=False,
        config=config,
        bound=(82.0, True),
    )
    assert row["sum_aoi"] == {
        "dqn": direct.sum_aoi,
        "distance": run_episode(model, DistancePolicy())[0],
        "random": evaluate(model, RandomWalkPolicy(), RANDOM_EPISODES, seed=1 * RANDOM_EPISODES).sum_aoi_mean,
    }
    assert (row["env_steps"], row["gradient_steps"]) == (direct.env_steps, direct.gradient_steps)
    assert (row["bound"], row["bound_optimal"], row["bound_method"]) == (82.0, True, "exact")
    policy = DQNPolicy.from_checkpoint(row["checkpoint"], scenario)
    assert run_episode(model, policy)[0] == row["sum_aoi"]["dqn"]


def test_every_trial_is_stored_once_with_its_files(serial):
    rows = read_results(serial)
    assert [r["key"] for r in rows] == [t.key for t in expand_trials(spec_from_dict(BASE))]
    assert {(r["status"], r["attempts"], r["error"]) for r in rows} == {("done", 1, None)}
    assert {r["bound"] for r in rows if r["scenario"] == "paper-1-y5"} == {14.0}
    assert {r["spec_hash"] for r in rows} == {spec_hash(spec_from_dict(BASE))}
    for row in rows:
        assert Path(row["checkpoint"]) == serial / "trials" / row["key"] / "dqn.pt"
        assert Path(row["checkpoint"]).is_file() and Path(row["metrics"]).is_file()
        assert not (serial / "trials" / row["key"] / "worker.pid").exists()


def test_resume_of_a_complete_sweep_runs_nothing(serial):
    before = stored_rows(serial)
    result = run_sweep(spec_from_dict(BASE), serial, workers=1, resume=True, progress=False)
    assert (result.done, result.failed, result.skipped) == (0, 0, 8)
    assert stored_rows(serial) == before


def test_a_killed_worker_s_trial_is_retried_and_the_sweep_completes(tmp_path):
    # one trial of about 3 s: it never stops early, so the kill lands while it trains
    spec = {
        "scenarios": ["paper-2"],
        "seeds": [0],
        "policies": ["dqn"],
        "train": {"steps": 32_000, "grid": {"stop_at_optimum": [False]}},
    }
    path = write_spec(tmp_path, spec)
    key = expand_trials(load_spec(path))[0].key
    out = tmp_path / "out"
    pid_file = out / "trials" / key / "worker.pid"
    process = sweep_process(path, "--workers", 1, "--out", out)
    wait_for(lambda: pid_file.exists() and pid_file.read_text().strip(), "the worker's pid")
    killed = int(pid_file.read_text())
    time.sleep(1.0)
    os.kill(killed, signal.SIGKILL)
    _, err = process.communicate(timeout=DEADLINE_S)
    assert process.returncode == 0, err
    [row] = read_results(out)
    assert (row["status"], row["attempts"], row["env_steps"]) == ("done", 2, 32_000)
    assert row["worker_pid"] != killed


def test_a_trial_that_raises_is_stored_failed_and_the_others_complete(tmp_path, capsys):
    # n_step beyond paper-2's 16 slots: no transition ever reaches the replay memory
    spec = {
        "scenarios": ["paper-2"],
        "seeds": [0],
        "policies": ["dqn"],
        "train": {"steps": 1024, "grid": {"n_step": [3, 1000]}},
    }
    path = write_spec(tmp_path, spec)
    good, bad = expand_trials(load_spec(path))
    code = main(["sweep", str(path), "--workers", "1", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 1
    rows = {row["key"]: row for row in read_results(tmp_path / "out")}
    assert (rows[good.key]["status"], rows[good.key]["attempts"]) == ("done", 1)
    assert (rows[bad.key]["status"], rows[bad.key]["attempts"]) == ("failed", 1)
    assert rows[bad.key]["error"].startswith("RuntimeError: ")
    assert err.splitlines() == [
        f"planner: trial {bad.key} (paper-2, seed 0) failed: {rows[bad.key]['error']}"
    ]


def test_an_interrupted_sweep_resumes_without_running_a_trial_twice(tmp_path, capsys):
    spec = {
        "scenarios": ["paper-1-y5"],
        "seeds": 4,
        "policies": ["dqn", "distance"],
        "train": {"steps": 4_000, "grid": {"stop_at_optimum": [False]}},
    }
    path = write_spec(tmp_path, spec)
    out = tmp_path / "out"
    process = sweep_process(path, "--workers", 1, "--out", out)
    wait_for(lambda: (out / "sweep.db").exists() and stored_done(out) > 0, "a first stored trial")
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=DEADLINE_S)
    before = stored_rows(out)
    assert process.returncode == 130
    assert err.splitlines()[-1] == (
        f"planner: sweep interrupted: {len(before)} of 4 trials "
        f"stored in {out / 'sweep.db'}; --resume runs the rest"
    )
    assert 1 <= len(before) < 4

    code = main(["sweep", str(path), "--workers", "1", "--out", str(out), "--resume"])
    assert code == 0
    assert capsys.readouterr().out.startswith(
        f"{out / 'sweep.db'}: {4 - len(before)} trials done, 0 failed, {len(before)} stored before"
    )
    after = stored_rows(out)
    assert sorted(after) == sorted(t.key for t in expand_trials(load_spec(path)))
    assert {key: after[key] for key in before} == before  # not run again
    assert {(r["status"], r["attempts"]) for r in read_results(out)} == {("done", 1)}


GRID_FIELDS = ", ".join(f.name for f in dataclasses.fields(DQNConfig) if f.name != "torch_threads")


def with_changes(**changes) -> dict:
    data = {**BASE, "train": {**BASE["train"]}}
    for dotted, value in changes.items():
        *parents, last = dotted.split("__")
        target = data
        for parent in parents:
            target = target[parent]
        if value is None:
            del target[last]
        else:
            target[last] = value
    return data


BAD_SPECS = [
    (with_changes(seed=[0]), "seed", "one of the known keys"),
    (with_changes(train__epochs=3), "train.epochs", "one of the known keys"),
    (with_changes(scenarios=["paper-9-*"]), "scenarios[0]", "a glob matching preset names"),
    (
        with_changes(scenarios=["paper-2", "missing.yaml"]),
        "scenarios[1]",
        "a preset name or a valid scenario file",
    ),
    (with_changes(scenarios=["bad-tau.yaml"]), "scenarios[0]", "field 'tau'"),
    (with_changes(seeds=[0, -1]), "seeds[1]", "an integer >= 0"),
    (with_changes(seeds=["one"]), "seeds[0]", "an integer >= 0"),
    (with_changes(policies=["dqn", "greedy"]), "policies[1]", "a policy (one of dqn, distance"),
    (with_changes(train=None), "train", "a train section"),
    (with_changes(train__preset="fast"), "train.preset[0]", "a training preset"),
    (
        with_changes(train__grid={"lerning_rate": [1e-3]}),
        "train.grid.lerning_rate",
        f"a hyperparameter of DQNConfig (one of {GRID_FIELDS})",
    ),
    (
        with_changes(train__grid={"torch_threads": [2]}),
        "train.grid.torch_threads",
        "a hyperparameter of DQNConfig",
    ),
    (with_changes(train__grid={"learning_rate": ["fast"]}), "train.grid.learning_rate[0]", "a number"),
    (
        with_changes(train__grid={"hidden_sizes": [200]}),
        "train.grid.hidden_sizes[0]",
        "a non-empty list of layer sizes",
    ),
    (with_changes(train__grid={"double_dqn": [1]}), "train.grid.double_dqn[0]", "true or false"),
    (with_changes(train__steps=0), "train.steps", "an integer >= 1"),
    (
        with_changes(train__steps_per_slot=100),
        "train.steps_per_slot",
        "either train.steps or train.steps_per_slot, not both",
    ),
    (with_changes(episodes={"random": 0}), "episodes.random", "an integer >= 1"),
    (with_changes(bound="tight"), "bound", "one of auto, exact, beam, none"),
    (with_changes(train__relaxations="no"), "train.relaxations", "true or false"),
]


@pytest.mark.parametrize(
    "data, field, expected", BAD_SPECS, ids=[f"{field}-{i}" for i, (_, field, _) in enumerate(BAD_SPECS)]
)
def test_a_bad_field_is_refused_before_any_trial_naming_it(tmp_path, capsys, data, field, expected):
    bad_tau = {**PRESETS["paper-2"].to_dict(), "tau": 0}
    (tmp_path / "bad-tau.yaml").write_text(yaml.safe_dump(bad_tau))
    path = write_spec(tmp_path, data)
    out = tmp_path / "out"
    code = main(["sweep", str(path), "--workers", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.splitlines()) == 1
    assert err.startswith(f"planner: error: {path}: field '{field}': expected ")
    assert expected in err
    assert not out.exists()


def test_the_unknown_hyperparameter_message_is_the_documented_one():
    with pytest.raises(SpecError) as caught:
        spec_from_dict(with_changes(train__grid={"lerning_rate": [1e-3]}), source="SPEC")
    assert str(caught.value) == (
        "SPEC: field 'train.grid.lerning_rate': expected a hyperparameter "
        f"of DQNConfig (one of {GRID_FIELDS})"
    )


def test_an_out_folder_holding_a_sweep_is_refused_without_resume(serial, tmp_path, capsys):
    path = write_spec(tmp_path, BASE)
    code = main(["sweep", str(path), "--out", str(serial)])
    assert code == 2
    assert capsys.readouterr().err == (
        f"planner: error: {serial} already holds a sweep (sweep.db): use --resume or another --out\n"
    )


def test_resume_with_another_spec_is_refused_naming_both_hashes(serial, tmp_path, capsys):
    other = {**BASE, "seeds": [0]}
    path = write_spec(tmp_path, other)
    code = main(["sweep", str(path), "--out", str(serial), "--resume"])
    err = capsys.readouterr().err
    assert code == 2
    assert err == (
        f"planner: error: {serial / 'sweep.db'} holds the sweep of spec "
        f"{spec_hash(spec_from_dict(BASE))}, not of this spec "
        f"{spec_hash(spec_from_dict(other))}: resume it with its own spec, or use "
        "another --out\n"
    )


def test_ray_without_the_extra_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    path = write_spec(tmp_path, BASE)
    code = main(["sweep", str(path), "--ray", "auto", "--out", str(tmp_path / "out")])
    assert code == 2
    assert capsys.readouterr().err == f"planner: error: {RAY_MISSING}\n"
    assert not (tmp_path / "out").exists()


def test_trials_go_scenario_preset_grid_point_seed():
    spec = spec_from_dict(
        {
            "scenarios": ["paper-4-*"],
            "seeds": 2,
            "policies": ["dqn", "random"],
            "train": {
                "preset": ["default", "paper"],
                "steps_per_slot": 100,
                "grid": {"learning_rate": [1e-3, "3e-3"]},
            },
        }
    )
    trials = expand_trials(spec)
    names = [f"paper-4-tau{tau}" for tau in range(10, 101, 10)]
    assert [(t.scenario, t.preset, t.hyperparameters, t.seed) for t in trials] == [
        (name, preset, {"learning_rate": lr}, seed)
        for name, preset, lr, seed in itertools.product(names, ["default", "paper"], [1e-3, 3e-3], [0, 1])
    ]
    assert [t.steps for t in trials] == [100 * PRESETS[t.scenario].tau for t in trials]
    assert {t.episodes["random"] for t in trials} == {1000}  # DEFAULT_EPISODES
    assert len({t.key for t in trials}) == len(trials) == 80


def test_the_spec_hash_follows_scenario_content_not_names(tmp_path):
    (tmp_path / "copy.yaml").write_text(yaml.safe_dump({**PRESETS["paper-2"].to_dict(), "name": "copy"}))
    by_name = spec_from_dict({**BASE, "scenarios": ["paper-2"]})
    by_file = spec_from_dict({**BASE, "scenarios": ["copy.yaml"]}, base_dir=tmp_path)
    assert by_file.scenarios[0].name == "copy"
    assert spec_hash(by_file) == spec_hash(by_name)
    assert spec_hash(spec_from_dict({**BASE, "scenarios": ["paper-2"], "seeds": [0]})) != spec_hash(by_name)


def test_relaxations_off_reaches_every_trial_and_its_training_and_on_keeps_the_stored_keys(monkeypatch):
    default, on = spec_from_dict(BASE), spec_from_dict(with_changes(train__relaxations=True))
    off = spec_from_dict(with_changes(train__relaxations=False))
    assert spec_hash(on) == spec_hash(default) != spec_hash(off)  # sweeps stored before still resume
    assert [t.key for t in expand_trials(on)] == [t.key for t in expand_trials(default)]
    trials = expand_trials(off)
    assert {t.relaxations for t in trials} == {False}
    assert not {t.key for t in trials} & {t.key for t in expand_trials(default)}
    import planner.learning.train
    from planner.experiments.sweep.jobs import _run_job

    calls = []

    def no_training(*args, **kwargs):
        calls.append(kwargs)
        raise RuntimeError("not trained here")

    monkeypatch.setattr(planner.learning.train, "train", no_training)
    trial = dataclasses.replace(trials[0], bound=(14.0, False, "beam"))
    assert _run_job(trial)["status"] == "failed"
    assert [c["relaxations"] for c in calls] == [False]


def test_the_example_spec_is_valid():
    spec = load_spec(Path(__file__).parent.parent / "examples" / "sweeps" / "paper-4.yaml")
    assert [s.name for s in spec.scenarios] == [f"paper-4-tau{t}" for t in range(10, 101, 10)]
    assert len(expand_trials(spec)) == 30


def test_report_tables_every_trial_and_plots_each_family(serial, capsys):
    text = report(serial)
    lines = text.splitlines()
    header = (
        "| trial | scenario | seed | preset | hyperparameters | G dqn | G distance | "
        "G random | bound | env steps | seconds | attempts | status |"
    )
    assert lines[lines.index(header) + 1] == "|" + "---|" * 13
    for row in read_results(serial):
        g = [f"{row['sum_aoi'][p]:.6g}" for p in ("dqn", "distance", "random")]
        bound = f"{row['bound']:.6g} (exact)"
        expected = (
            f"| {row['key']} | {row['scenario']} | {row['seed']} | default | "
            f"learning_rate={row['hyperparameters']['learning_rate']} | "
            f"{' | '.join(g)} | {bound} | {row['env_steps']} | {row['seconds']:.1f} | "
            "1 | done |"
        )
        assert expected in lines
    for family in ("paper-1", "scenarios"):  # paper-1-y5 against y; paper-2 has no axis
        assert (serial / f"report-{family}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["sweep", "--report", str(serial)]) == 0
    assert capsys.readouterr().out == text

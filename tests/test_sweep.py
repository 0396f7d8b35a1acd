"""Sweeps: validated before the first run, every combination run, finished runs skipped on restart."""

import json

import pytest

from hopper_mjx.config import ConfigError
from hopper_mjx.sweep import parse_shard, plan, run_sweep
from hopper_mjx.train import train

# The task and algorithm of test_train's TINY run, so the compiled iteration is shared in one session.
BASE = {
    "iterations": 2,
    "env": {"drop_height": 0.05, "horizon_steps": 1000},
    "ars": {"num_directions": 2, "top_directions": 1},
    "evaluation": {"every": 2, "episodes": 2},
    "runtime": {"num_devices": 1, "chunk_control_steps": 50, "checkpoint_every": 2},
}


def _sweep(tmp_path, **spec):
    path = tmp_path / "sweep.json"
    path.write_text(json.dumps({"base": BASE, **spec}))
    return path


def test_plan_expands_grid_list_and_seeds(tmp_path):
    """A 2x2 grid plus one listed override set, times 2 seeds, gives 10 validated runs."""
    path = _sweep(
        tmp_path,
        grid={"ars.step_size": [0.01, 0.02], "env.start_ang_vel": [0.0, 0.1]},
        list=[{"ars.noise_std": 0.05}],
        seeds=[0, 1],
    )
    runs, solved = plan(path)
    assert len(runs) == 10 and solved == 0.9
    assert {
        (c.ars.step_size, c.env.start_ang_vel, c.seed) for _, o, c in runs if o and "ars.step_size" in o
    } == {(a, b, s) for a in (0.01, 0.02) for b in (0.0, 0.1) for s in (0, 1)}
    assert len({name for name, _, _ in runs}) == 10


@pytest.mark.parametrize(
    ("spec", "key"),
    [
        ({"grid": {"ars.stepsize": [0.1]}}, "ars.stepsize: unknown key"),
        ({"grid": {"env.drop_height": [-1.0]}}, "env.drop_height"),
        ({"list": [{"ars.num_directions": "x"}]}, "ars.num_directions: expected int"),
        ({"list": [{"seed": 3}]}, "seeds"),
        ({"seeds": []}, "sweep.seeds"),
        ({"gird": {}}, "sweep.gird: unknown key"),
    ],
)
def test_invalid_sweep_fails_before_any_run_naming_the_key(tmp_path, spec, key):
    """A bad key anywhere in the sweep stops it before the first run starts."""
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        run_sweep(_sweep(tmp_path, **spec), tmp_path / "out", train_fn=pytest.fail)
    assert not (tmp_path / "out").exists()


def test_sweep_runs_everything_then_skips_finished_runs(tmp_path):
    """Two budgets run and are summarised; a restart trains nothing and gives the same table."""
    path = _sweep(tmp_path, grid={"iterations": [2, 4]})
    calls = []

    def counting_train(cfg, out, resume=False):
        calls.append(out.name)
        return train(cfg, out, resume=resume)

    first = run_sweep(path, tmp_path / "out", counting_train, log=lambda _: None)
    assert len(calls) == 2 and len(first) == 2
    assert [r["episodes"] for r in first] == [8, 16]
    assert all(r["final_eval_s"] is not None for r in first)
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert summary.count("\n") == 4 and "iterations" in summary
    assert (tmp_path / "out" / "summary.csv").exists() and (tmp_path / "out" / "learning_curves.png").exists()
    again = run_sweep(path, tmp_path / "out", counting_train, log=lambda _: None)
    assert len(calls) == 2
    assert again == first


def test_two_shards_split_the_runs_and_each_summarises_what_has_finished(tmp_path):
    """Shard 0/2 trains runs 0 and 2 of three; its summary lists those two. Shard 1/2 then trains run
    1 only, and its summary holds all three in planned order, as one whole sweep's would."""
    path = _sweep(tmp_path, grid={"iterations": [2, 4, 6]})
    calls = []

    def counting_train(cfg, out, resume=False):
        calls.append(cfg.iterations)
        return train(cfg, out, resume=resume)

    first = run_sweep(path, tmp_path / "out", counting_train, log=lambda _: None, shard=(0, 2))
    assert calls == [2, 6] and [r["episodes"] for r in first] == [8, 24]
    second = run_sweep(path, tmp_path / "out", counting_train, log=lambda _: None, shard=(1, 2))
    assert calls == [2, 6, 4] and [r["episodes"] for r in second] == [8, 16, 24]
    assert (tmp_path / "out" / "summary.md").read_text().count("\n") == 5
    assert not list((tmp_path / "out").glob(".*tmp*"))


@pytest.mark.parametrize(
    ("spec", "environ", "expected"),
    [
        ("1/3", {"SLURM_ARRAY_TASK_ID": "0", "SLURM_ARRAY_TASK_COUNT": "9"}, (1, 3)),
        (
            None,
            {"SLURM_ARRAY_TASK_ID": "5", "SLURM_ARRAY_TASK_COUNT": "4", "SLURM_ARRAY_TASK_MIN": "3"},
            (2, 4),
        ),
        (None, {"SLURM_ARRAY_TASK_ID": "1", "SLURM_ARRAY_TASK_COUNT": "2"}, (1, 2)),
        (None, {}, (0, 1)),
    ],
)
def test_shard_comes_from_the_flag_else_the_array_job(spec, environ, expected):
    assert parse_shard(spec, environ) == expected


@pytest.mark.parametrize("spec", ["2/2", "-1/2", "1", "a/b", "1/0"])
def test_bad_shard_is_a_config_error(spec):
    with pytest.raises(ConfigError, match="--shard"):
        parse_shard(spec, {})


def test_an_override_in_the_layout_before_sets_the_key_at_its_new_place(tmp_path):
    """A sweep file written before the config was grouped by concern plans the same runs, under the
    same names, over a base in today's layout (which sets the new keys itself)."""
    old = plan(_sweep(tmp_path, list=[{"ars.symmetric_policy": False, "eval_every": 1}]))[0]
    new = plan(_sweep(tmp_path, list=[{"policy.symmetric": False, "evaluation.every": 1}]))[0]
    assert [c for _, _, c in old] == [c for _, _, c in new]
    assert old[0][2].policy.symmetric is False and old[0][2].evaluation.every == 1
    assert old[0][0] == "ars.symmetric_policy=False,eval_every=1,seed=0"

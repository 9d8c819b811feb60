"""Curricula (`[[train.curriculum]]`): ordered stages of the task, each promoted by its step
budget or its validation success; the stage is a metric and shows in `runs show`; the best
checkpoint is the last stage's; resume is exact across a promotion (with a world mix too);
a stage that cannot be trained is one line and nothing is stored."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from navrl.checkpoints import decode
from navrl.runs import open_store
from tests.helpers import TINY, cli

EASY = '["sim.world=empty", "sim.task.goal_radius_m=2.9", "sim.task.min_goal_distance_m=0.0"]'
"""A stage every policy passes: the goal region covers most of the empty arena."""


def _config(tmp_path: Path, stages: str, name: str = "cur.toml") -> str:
    path = tmp_path / name
    path.write_text(stages + "\n" + TINY)
    return str(path)


def _stages(store, ref) -> list[tuple[int, int]]:
    series = store.metric_history(ref, "curriculum/stage")
    return [(step, int(v)) for step, v in zip(series.steps, series.values, strict=True)]


def test_a_step_budget_and_a_success_promote(tmp_path: Path):
    cfg = _config(
        tmp_path,
        f"""
[[train.curriculum]]
settings = {EASY}
until_success = 0.5
window = 1

[[train.curriculum]]
settings = ["sim.world=pillars"]
max_steps = 600

[[train.curriculum]]
settings = ["sim.world=boxes"]
""",
    )
    db = str(tmp_path / "runs.db")
    code, out = cli("train", "--config", cfg, "--steps", "2400", "--store", db, "--json")
    assert code == 0, out
    with open_store(db) as store:
        stages = _stages(store, 1)
        evaluations = store.list_evaluations(1)
        best = [c for c in store.list_checkpoints(1) if c.kind == "best"]
        run = store.get_run(1)
    # passed at the first evaluation (400 steps), the next step is the stage's last
    assert [v for _, v in stages if _ <= 400] == [1, 1] and stages[2][1] == 2
    entered = next(step for step, v in stages if v == 3)
    assert 404 + 600 <= entered <= 404 + 600 + 200  # the budget, logged at the next window
    assert [e.world for e in evaluations][:2] == ["empty", "pillars"] and evaluations[-1].world == "boxes"
    assert best and all(c.step >= 1000 for c in best)  # only the last stage's evaluations pick the best
    assert run.world == "boxes"
    code, out = cli("runs", "show", "1", "--store", db)
    assert "curriculum in stage 3 of 3" in out, out


def test_resume_is_exact_across_a_promotion_and_a_world_mix(tmp_path: Path):
    cfg = _config(
        tmp_path,
        """
[[train.curriculum]]
settings = ["sim.world=empty,pillars"]
max_steps = 600

[[train.curriculum]]
settings = ["sim.world=boxes,maze"]
""",
    )
    db = str(tmp_path / "runs.db")
    args = ("--config", cfg, "--seed", "3", "--store", db)
    assert cli("train", *args, "--steps", "1600", "--name", "whole")[0] == 0
    code, out = cli("train", *args, "--steps", "400", "--name", "split")  # stopped inside stage 1
    assert code == 0 and "ended in stage 1 of 2 of its curriculum" in out, out
    assert cli("resume", "split", "--steps", "800", "--store", db)[0] == 0  # the promotion falls in here
    assert cli("resume", "split", "--steps", "1600", "--store", db)[0] == 0
    with open_store(db) as store:
        a, b = store.get_run("whole"), store.get_run("split")
        for key in ("curriculum/stage", "learner/loss", "eval/success_rate", "train/maze/episodes"):
            x, y = store.metric_history(a.id, key), store.metric_history(b.id, key)
            assert x.values and (x.steps, x.values) == (y.steps, y.values), key
        assert [e.success_rate for e in store.list_evaluations(a.id)] == [
            e.success_rate for e in store.list_evaluations(b.id)
        ]
        states = [decode(store.load_checkpoint(store.find_checkpoint(r.id, "last"), "state")) for r in (a, b)]
    assert states[0]["loop"]["stage"] == states[1]["loop"]["stage"] == 1
    for name, tensor in states[0]["learner"]["q_net"].items():
        assert tensor.equal(states[1]["learner"]["q_net"][name]), name


def test_compare_scores_a_curriculum_run_on_its_last_stage_in_the_same_world(tmp_path: Path):
    """An easy first stage in the run's own world: its evaluations are not the run's."""
    easy = '["sim.task.goal_radius_m=2.9", "sim.task.min_goal_distance_m=0.0"]'
    cfg = _config(tmp_path, f"[[train.curriculum]]\nsettings = {easy}\nmax_steps = 400\n[[train.curriculum]]")
    db = str(tmp_path / "runs.db")
    assert cli("train", "--config", cfg, "--steps", "1200", "--store", db)[0] == 0
    with open_store(db) as store:
        steps = [(e.step, e.success_rate) for e in store.list_evaluations(1)]
    assert steps[0][0] == 400 and steps[0][1] > max(rate for _, rate in steps[1:])  # the easy stage's
    code, out = cli("compare", "1", "--eval", "best", "--store", db, "--json")
    assert code == 0, out
    scored = json.loads(out)["runs"][0]
    assert scored["best"]["step"] > 400, out
    # The easy stage worked (≥ 90%), the run's own task never did: no time to a working policy.
    assert steps[0][1] >= 0.9 > max(rate for _, rate in steps[1:]) and scored["working_s"] is None, out


def test_evaluation_of_a_curriculum_run_is_in_its_last_stage(tmp_path: Path):
    cfg = _config(
        tmp_path,
        """
[[train.curriculum]]
settings = ["sim.world=empty"]
max_steps = 200

[[train.curriculum]]
settings = ["sim.world=pillars"]
""",
    )
    db = str(tmp_path / "runs.db")
    assert cli("train", "--config", cfg, "--steps", "800", "--store", db)[0] == 0
    code, out = cli("eval", "1", "--episodes", "2", "--store", db, "--json")
    assert code == 0 and json.loads(out)["world"] == "pillars", out
    code, out = cli("render", "1", "--episodes", "2", "-o", str(tmp_path / "r.png"), "--store", db, "--json")
    assert code == 0 and json.loads(out)["world"] == "pillars", out
    code, out = cli(
        "eval", "1", "--episodes", "1", "--record", str(tmp_path / "r.mcap"), "--store", db, "--json"
    )
    assert code == 0, out
    from navrl.recording import read_recording

    assert read_recording(tmp_path / "r.mcap").world.name == "pillars"
    target = tmp_path / "p.pt"
    code, out = cli("export", "checkpoint", "1", "--format", "state-dict", "-o", str(target), "--store", db)
    assert code == 0, out
    assert json.loads(Path(str(target) + ".json").read_text())["world"] == "pillars"


@pytest.mark.parametrize(
    ("stages", "needle"),
    [
        (
            '[[train.curriculum]]\nsettings = ["dqn.lr=0.1"]\nmax_steps = 10',
            "a stage changes the task (sim.*",
        ),
        (
            '[[train.curriculum]]\nsettings = ["sim.lidar.n_beams=18"]\nmax_steps = 10\n'
            "[[train.curriculum]]\nsettings = []",
            "train.curriculum[0]: changes the observation or action shapes",
        ),
        (
            '[[train.curriculum]]\nsettings = ["sim.world=empty"]\n[[train.curriculum]]\nsettings = []',
            "train.curriculum[0]: never ends",
        ),
        (
            '[[train.curriculum]]\nsettings = ["sim.world=nowhere"]',
            "train.curriculum[0]: world: unknown world 'nowhere'",
        ),
        ('[[train.curriculum]]\nsettings = ["sim.world"]', "is not key=value"),
        ("[[train.curriculum]]\nuntil_success = 1.5", "until_success: must be in (0, 1]"),
        ("".join("[[train.curriculum]]\nmax_steps = 5\n" for _ in range(9)), "has 9 stages; at most 8"),
        (
            'algo = "dwa"\n[[train.curriculum]]\nsettings = ["sim.world=empty"]',
            "dwa does not learn from episodes",
        ),
        (
            'env = "swingup"\n[[train.curriculum]]\nsettings = ["sim.world=empty"]\nmax_steps = 10\n'
            "[[train.curriculum]]",
            "env 'swingup' has no stages",
        ),
        (  # the same actions in another order: another mirror image of each
            '[[train.curriculum]]\nsettings = ["sim.discrete_actions=[[1.0, 0.0], [1.0, -0.5], [1.0, 0.5], '
            '[1.0, -1.0], [1.0, 1.0], [0.2, -1.0], [0.2, 1.0]]"]\nmax_steps = 10\n[[train.curriculum]]',
            "train.curriculum[0]: changes the task's mirror image",
        ),
    ],
)
def test_a_stage_that_cannot_be_trained_is_one_line_and_nothing_is_stored(tmp_path: Path, stages, needle):
    db = str(tmp_path / "runs.db")
    code, out = cli("create", "--config", _config(tmp_path, stages), "--store", db)
    assert code == 1 and needle in out and len(out.strip().splitlines()) == 1, out
    assert not Path(db).exists()  # checked before any store is opened: none is made


@pytest.mark.parametrize(
    ("stages", "overrides", "needle"),
    [
        (  # 3 x 400 episodes: some twice, of the run's 1,000 validation episodes
            "[[train.curriculum]]\nuntil_success = 0.9\nwindow = 3\n[[train.curriculum]]",
            ["train.eval_episodes=400"],
            "train.curriculum[0].window: pools 3 evaluations of 400 episodes, more than the run's 1,000",
        ),
        (
            "",
            ["train.eval_episodes=600", "train.stop_at_success=0.9"],
            "train.stop_window: pools 2 evaluations",
        ),
    ],
)
def test_a_rule_cannot_pool_more_episodes_than_the_run_validates_on(
    tmp_path: Path, stages, overrides, needle
):
    db = str(tmp_path / "runs.db")
    sets = [arg for item in overrides for arg in ("--set", item)]
    code, out = cli("create", "--config", _config(tmp_path, stages), *sets, "--store", db)
    assert code == 1 and needle in out and len(out.strip().splitlines()) == 1, out
    assert not Path(db).exists()


def test_episodes_that_end_on_the_promotion_step_are_counted(tmp_path: Path, monkeypatch):
    # Seven-step episodes in an empty arena all time out together; the budget (80 steps: 20
    # of the 4 robots) is spent after step 20, so step 21 is the stage's last, and the last
    # of four episodes: they ended, and count.
    from navrl.runs import create_run, start_training
    from navrl.sim.env import VecNavEnv

    ended = []
    step = VecNavEnv.step

    def counting(self, action):
        out = step(self, action)
        ended.append(int((out[2] | out[3]).sum()))
        return out

    monkeypatch.setattr(VecNavEnv, "step", counting)
    cfg = _config(
        tmp_path,
        """
[[train.curriculum]]
settings = ["sim.world=empty", "sim.task.max_steps=7"]
max_steps = 80

[[train.curriculum]]
settings = ["sim.world=empty"]
""",
    )
    with open_store(str(tmp_path / "runs.db"), create=True) as store:
        run = create_run(store, config_file=cfg, steps=200)
        trainer = start_training(store, run, resume=False)
        try:
            trainer.train()
            assert trainer.loop.stage == 1
            assert ended[20] == 4  # the promotion step ended four episodes
            assert trainer.loop.episodes == sum(ended)
        finally:
            trainer.close()

"""navrl compare: choosing runs, scoring, grouping, statistics, warnings, plots, bad input.

The runs are written straight into a store (no training): each has a config, periodic
evaluations with an `eval/success_rate` curve, `time/wall_s` rows and optionally a test
evaluation, so every figure the comparison prints is known in advance.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from navrl.compare import compare
from navrl.config import RunConfig, apply_overrides, to_dict
from navrl.errors import NavrlError
from navrl.evaluate import EvalResult, eval_seed, validation_block_seed, validation_seed
from navrl.pictures import plot_comparison as plot
from navrl.stats import iqm
from navrl.store import EpisodeResult, Store
from tests.helpers import cli, read_only_view

EVAL_STEPS = (10_000, 20_000, 30_000)


def episodes(success: int, n: int, seed: int) -> list[EpisodeResult]:
    """``success`` successes then collisions, out of n."""
    return [
        EpisodeResult(
            seed=seed + k,
            outcome="success" if k < success else "collision",
            episode_return=10.0 if k < success else -5.0,
            steps=100,
            path_length_m=5.0,
            optimal_distance_m=4.0,
        )
        for k in range(n)
    ]


def evaluation(st: Store, run, step: int, success: int, n: int, seed: int) -> None:
    result = EvalResult(
        world=run.world, eval_seed=seed, deterministic=True, episodes=episodes(success, n, seed)
    )
    st.add_evaluation(run.id, step=step, episodes=result.episodes, **result.summary())


def add_run(
    st: Store,
    *,
    seed: int,
    overrides: dict | None = None,
    curve: tuple[int, ...] = (2, 5, 8),
    test: int | None = None,
    test_episodes: int = 20,
    finish: bool = True,
    name: str | None = None,
):
    """A run with periodic evaluations of 10 episodes (successes = curve) and an optional test."""
    cfg = apply_overrides(
        RunConfig(), {"train.seed": seed, "train.steps": EVAL_STEPS[-1], **(overrides or {})}
    )
    run = st.create_run(
        algo=cfg.algo,
        world=cfg.sim.world,
        config=to_dict(cfg),
        seed=seed,
        steps_planned=EVAL_STEPS[-1],
        name=name,
    )
    st.update_status(run.id, "running")
    for n, (step, success) in enumerate(zip(EVAL_STEPS, curve, strict=False)):
        evaluation(st, run, step, success, 10, validation_block_seed(seed, n, 10))
        st.log_metrics(run.id, [("eval/success_rate", step, success / 10), ("time/wall_s", step, 30.0)])
    if test is not None:
        evaluation(st, run, EVAL_STEPS[-1], test, test_episodes, eval_seed(0))
    if finish:
        st.update_status(run.id, "finished", steps_done=EVAL_STEPS[-1])
    return st.get_run(run.id)


@pytest.fixture
def store(tmp_path: Path):
    with Store.open(str(tmp_path / "runs.db")) as st:
        yield st


@pytest.fixture
def ablation(store: Store) -> Store:
    """Two configs × three seeds; the dueling runs are better on every seed."""
    for seed, test in zip((1, 2, 3), (12, 14, 16), strict=True):
        add_run(store, seed=seed, overrides={"dqn.dueling": False}, test=test)
    for seed, test in zip((1, 2, 3), (17, 18, 20), strict=True):
        add_run(store, seed=seed, curve=(4, 8, 9), test=test)
    return store


def test_groups_are_the_runs_with_the_same_settings_but_the_seed(ablation: Store) -> None:
    c = compare(ablation)
    assert c.source == "test" and c.metric == "success_rate"
    assert c.differing == ["dqn.dueling"]
    assert [g.label for g in c.groups] == ["dqn.dueling=false", "dqn.dueling=true"]
    plain, dueling = c.groups
    assert [r.score for r in plain.runs] == [0.6, 0.7, 0.8]
    assert plain.iqm == pytest.approx(iqm([0.6, 0.7, 0.8]))
    assert plain.mean == pytest.approx(0.7) and plain.se == pytest.approx(0.1 / np.sqrt(3))
    assert plain.iqm_ci[0] <= plain.iqm <= plain.iqm_ci[1]
    (pair,) = c.pairs
    assert (pair.a, pair.b) == (plain.label, dueling.label)
    assert pair.improvement.probability == 0.0  # every dueling seed beats every plain seed
    assert c.warnings == []
    r = c.runs[0]
    assert r.final.step == 30_000 and r.best.success_rate == 0.8 and r.test.episodes == 20
    assert r.wall_s == 90.0 and r.sps == pytest.approx(30_000 / 90)


def test_scores_come_from_test_episodes_only_when_every_run_has_them(store: Store) -> None:
    add_run(store, seed=1, test=15)
    add_run(store, seed=2)
    c = compare(store)
    assert c.source == "final"
    assert [r.score for r in c.runs] == [0.8, 0.8]
    with pytest.raises(NavrlError, match=r"run 2 .* has no test evaluation; evaluate it with `navrl eval 2`"):
        compare(store, source="test")
    assert [r.score for r in compare(store, source="best").runs] == [0.8, 0.8]


def test_best_is_the_best_periodic_evaluation(store: Store) -> None:
    add_run(store, seed=1, curve=(2, 9, 6))
    c = compare(store, source="best")
    assert c.runs[0].score == 0.9 and c.runs[0].best.step == 20_000
    assert compare(store, source="final").runs[0].score == 0.6


def test_lower_is_better_metrics_flip_the_probability(ablation: Store) -> None:
    c = compare(ablation, metric="collision_rate")
    assert not c.higher_is_better
    # Plain runs collide more on every seed (P(collision plain > dueling) = 1), so P(plain better) = 0.
    assert c.pairs[0].improvement.probability == 0.0
    assert c.groups[0].mean == pytest.approx(0.3)


def test_where_filters_on_settings_status_and_names(ablation: Store) -> None:
    assert {r.run.id for r in compare(ablation, where=["dqn.dueling=false"]).runs} == {1, 2, 3}
    assert {r.run.id for r in compare(ablation, where=["dqn.dueling!=false"]).runs} == {4, 5, 6}
    assert len(compare(ablation, where=["train.seed=2", "status=finished"]).runs) == 2
    assert len(compare(ablation, where=["seed=2", "world=boxes", "tag!=x"]).runs) == 2
    assert {r.run.id for r in compare(ablation, ["1", "4"], where=["dqn.lr=5e-4"]).runs} == {1, 4}
    with pytest.raises(NavrlError, match=r"did you mean 'dqn.dueling'"):
        compare(ablation, where=["dqn.duelling=true"])
    with pytest.raises(NavrlError, match=r"not of the form key=value"):
        compare(ablation, where=["dqn.dueling"])
    with pytest.raises(NavrlError, match=r"nothing to compare: no run matches sim.world=maze$"):
        compare(ablation, where=["sim.world=maze"])
    with pytest.raises(
        NavrlError, match=r"no run matches seed=abc; seed holds numbers \(e.g. \d+\), not the word 'abc'"
    ):
        compare(ablation, where=["seed=abc"])
    with pytest.raises(NavrlError, match=r"dqn.lr holds numbers .*, not the word 'fast'"):
        compare(ablation, where=["dqn.lr=fast", "status=finished"])


def test_group_by_given_keys(ablation: Store) -> None:
    c = compare(ablation, group_by=["world"])
    assert [g.label for g in c.groups] == ["world=boxes"] and len(c.groups[0].runs) == 6
    assert c.pairs == []
    with pytest.raises(NavrlError, match=r"--group-by: unknown key 'dqn.duel'"):
        compare(ablation, group_by=["dqn.duel"])


def test_warns_about_protocols_versions_lengths_and_unfinished_runs(store: Store, monkeypatch) -> None:
    add_run(store, seed=1, test=15)
    add_run(store, seed=2, test=150, test_episodes=200)
    (warning,) = compare(store).warnings
    assert warning == "runs were evaluated under different protocols: episodes 20 / 200"

    monkeypatch.setattr("navrl.store.runs.__version__", "0.0.1")
    monkeypatch.setattr("navrl.store.evaluations.__version__", "0.0.1")
    add_run(store, seed=3, test=15, finish=False)
    warnings = compare(store, ["1", "3"]).warnings
    assert any("different navrl versions" in w and "0.0.1" in w for w in warnings)
    assert "runs not finished: 3 (running)" in warnings
    # validation episodes differ from run to run and from evaluation to evaluation by design
    add_run(store, seed=4, curve=(5,), name="short")
    add_run(store, seed=5, curve=(2, 5, 8), name="long")
    assert compare(store, ["short", "long"], source="final").warnings == []


def test_runs_of_a_group_with_the_same_seed_are_flagged(store: Store) -> None:
    add_run(store, seed=1)
    add_run(store, seed=1)
    assert any("share a seed" in w for w in compare(store).warnings)


def test_runs_without_evaluations(store: Store) -> None:
    add_run(store, seed=1, curve=())
    with pytest.raises(
        NavrlError, match=r"run 1 .* has no evaluation to compare; evaluate it with `navrl eval 1`"
    ):
        compare(store, ["1"])
    with pytest.raises(NavrlError, match="none of the matching runs has an evaluation"):
        compare(store)
    add_run(store, seed=2)
    c = compare(store)
    assert [r.run.id for r in c.runs] == [2] and "left out, no evaluation: 1" in c.warnings[0]


def test_plot_is_a_real_png(ablation: Store, tmp_path: Path) -> None:
    import matplotlib.image as mpimg

    path = plot(compare(ablation), tmp_path / "cmp.png")
    image = mpimg.imread(path)
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 600
    colours = {tuple(px) for px in (image[..., :3].reshape(-1, 3) * 255).astype(int)[::7]}
    assert len(colours) > 20  # curves, bands, bars, text: not a blank canvas
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith((".tmp", ".part"))]


def test_groups_in_different_worlds_get_no_probability_but_no_crash(store: Store) -> None:
    for seed in (1, 2):
        add_run(store, seed=seed, test=15)
        add_run(store, seed=seed, overrides={"sim.world": "pillars"}, test=18)
    c = compare(store)
    assert [g.label for g in c.groups] == ["sim.world=boxes", "sim.world=pillars"]
    (pair,) = c.pairs
    assert pair.improvement is None
    assert any("no common world" in w for w in c.warnings)
    assert not any("share a seed" in w for w in compare(store, group_by=["algo"]).warnings)
    code, out = cli("compare", "--store", store.url)
    assert code == 0 and "no world in common" in out


def test_a_run_made_from_a_world_file_is_scored_by_its_evaluations(store: Store) -> None:
    # A run created from a world file stores the file's path; its evaluations store the world's name.
    cfg = apply_overrides(RunConfig(), {"train.steps": 30_000})
    run = store.create_run(algo="dqn", world="lab.toml", config=to_dict(cfg), seed=0, steps_planned=30_000)
    for seed, success in ((validation_seed(0), 7), (eval_seed(0), 9)):
        outcomes = episodes(success, 10, 0)
        result = EvalResult(world="lab", eval_seed=seed, deterministic=True, episodes=outcomes)
        store.add_evaluation(run.id, step=30_000, episodes=result.episodes, **result.summary())
    c = compare(store)
    assert c.source == "test" and c.runs[0].score == 0.9 and c.runs[0].final.success_rate == 0.7


def test_where_none_matches_unset_optional_settings(ablation: Store) -> None:
    add_run(ablation, seed=4, overrides={"dqn.max_grad_norm": None}, test=15)
    assert [r.run.id for r in compare(ablation, where=["dqn.max_grad_norm=none"]).runs] == [7]
    assert [r.run.id for r in compare(ablation, where=["dqn.max_grad_norm=null"]).runs] == [7]
    assert len(compare(ablation, where=["dqn.max_grad_norm!=none"]).runs) == 6  # 10.0 by default
    with pytest.raises(NavrlError, match="no run matches"):
        compare(ablation, where=["td3.max_grad_norm=none"])  # dqn runs have no td3 section


def test_settings_of_the_other_algorithm_neither_match_nor_differ(store: Store) -> None:
    add_run(store, seed=1, overrides={"dqn.lr": 1e-3}, test=15)
    add_run(store, seed=1, overrides={"algo": "td3", "sim.action": "continuous"}, test=12)
    assert [r.run.id for r in compare(store, where=["dqn.lr=1e-3"]).runs] == [1]
    assert [r.run.id for r in compare(store, where=["dqn.lr!=1e-3"]).runs] == [2]
    c = compare(store)
    assert "dqn.lr" not in c.differing and {"algo", "sim.action"} <= set(c.differing)
    assert [g.label for g in c.groups] == ["algo=dqn sim.action=discrete", "algo=td3 sim.action=continuous"]


def test_one_run_groups_have_no_interval(store: Store) -> None:
    add_run(store, seed=1, test=15)
    add_run(store, seed=2, overrides={"dqn.dueling": False}, test=10)
    c = compare(store)
    assert all(g.iqm_ci is None for g in c.groups) and c.pairs[0].ci is None
    _, out = cli("compare", "--store", store.url, "--markdown")
    assert "| 75.0% [-] | 75.0% |" in out and "| 1.00 [-] |" in out


def test_group_by_seed_and_no_pairs_beyond_twenty_groups(store: Store) -> None:
    for seed in range(22):
        add_run(store, seed=seed, curve=(5,))
    c = compare(store, group_by=["seed"])
    assert len(c.groups) == 22 and c.pairs == []
    assert any("at most 20" in w for w in c.warnings)
    assert not any("share a seed" in w for w in c.warnings)


def test_steps_and_path_length_have_no_better_direction(ablation: Store) -> None:
    c = compare(ablation, metric="mean_steps")
    assert c.higher_is_better is None
    _, out = cli("compare", "--store", ablation.url, "--metric", "mean_steps", "--markdown")
    assert "P(A higher than B)" in out and "neither higher nor lower is better" in out


# -- the command --------------------------------------------------------------------------


def test_cli_prints_the_tables(ablation: Store, tmp_path: Path) -> None:
    code, out = cli("compare", "--store", ablation.url, "--plot", str(tmp_path / "c.png"))
    assert code == 0, out
    for text in (
        "runs",
        "groups (higher is better)",
        "probability of improvement",
        "dqn.dueling=false",
        "G2",
    ):
        assert text in out
    assert "scores: success_rate of each run's test (navrl eval) evaluation, 20 episodes" in out
    assert (tmp_path / "c.png").stat().st_size > 10_000


def test_cli_json(ablation: Store) -> None:
    code, out = cli("compare", "1", "2", "3", "4", "5", "6", "--store", ablation.url, "--json")
    assert code == 0, out
    data = json.loads(out)
    assert [g["n"] for g in data["groups"]] == [3, 3]
    assert data["pairs"][0]["p_a_better"] == 0.0
    assert data["runs"][0]["settings"] == {"dqn.dueling": False}
    assert data["runs"][0]["test"]["episodes"] == 20


def test_cli_markdown(ablation: Store) -> None:
    code, out = cli("compare", "--store", ablation.url, "--markdown")
    assert code == 0, out
    lines = out.splitlines()
    assert lines[0] == "| group | settings | runs | IQM success_rate [95% CI] | mean ± SE |"
    assert lines[2].startswith("| G1 | `dqn.dueling=false` | 3 | 70.0% [")
    assert "| G1 | G2 | 0.00 [0.00, 0.00] | 0.100 |" in lines
    assert lines[-1] == (
        "scores: success_rate of each run's test (navrl eval) evaluation, 20 episodes; "
        "6 runs, higher is better."
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["compare", "99"], "no run"),
        (["compare", "--where", "algo=td3"], "nothing to compare"),
        (["compare", "--metric", "sucess_rate"], "did you mean 'success_rate'"),
        (["compare", "--eval", "latest"], "--eval must be one of"),
        (["compare", "--plot", "/nonexistent-dir/c.png"], "cannot write /nonexistent-dir/c.png"),
        (["compare", "--plot", "runs.db"], "the command uses that file itself"),
        (["compare", "--plot", "c.png/"], "cannot write c.png/"),
    ],
)
def test_cli_bad_input_is_one_line(
    ablation: Store, tmp_path: Path, monkeypatch, args: list[str], message: str
) -> None:
    monkeypatch.chdir(tmp_path)  # beside the store, runs.db
    code, out = cli(*args, "--store", ablation.url)
    assert code == 1
    assert message in out and len(out.strip().splitlines()) == 1 and "Traceback" not in out


def test_cli_on_an_empty_store(tmp_path: Path) -> None:
    Store.open(str(tmp_path / "empty.db")).close()
    code, out = cli("compare", "--store", str(tmp_path / "empty.db"))
    assert code == 1 and "nothing to compare: the store has no runs" in out


def test_plot_legend_drops_the_prefix_every_key_shares() -> None:
    from navrl.compare import short_label

    assert (
        short_label({"dqn.double": False, "dqn.replay.enabled": True}) == "double=false replay.enabled=true"
    )
    assert short_label({"dqn.lr": 0.001, "algo": "dqn"}) == "dqn.lr=0.001 algo=dqn"


def test_a_run_never_trained_says_so(store: Store) -> None:
    cfg = RunConfig()
    run = store.create_run(algo="dqn", world="boxes", config=to_dict(cfg), seed=0, steps_planned=10)
    with pytest.raises(NavrlError, match=rf"has not been trained; train it with `navrl train {run.id}`"):
        compare(store, [str(run.id)])
    with pytest.raises(NavrlError, match="has no checkpoint yet; train it first"):
        store.find_checkpoint(run.id, "best")


def test_read_only_commands_create_no_store(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("NAVRL_STORE", raising=False)
    for args in (["compare"], ["runs", "list"], ["export", "checkpoint", "1"], ["eval", "1"]):
        code, out = cli(*args)
        assert code == 1 and "no store at" in out and "navrl train" in out, (args, out)
    assert list(tmp_path.iterdir()) == []


def test_a_store_in_a_folder_this_user_cannot_write_is_read_and_never_written(tmp_path: Path) -> None:
    folder = tmp_path / "results"
    folder.mkdir()
    made = str(folder / "s.db")
    code, _ = cli("create", "--algo", "dqn", "--steps", "100", "--name", "kept", "--store", made)
    assert code == 0 and sorted(p.name for p in folder.iterdir()) == ["s.db"]  # closed: no -wal, -shm
    with read_only_view(folder, tmp_path / "view") as view:
        db = str(view / "s.db")
        code, out = cli("runs", "list", "--json", "--store", db)
        assert code == 0 and [r["name"] for r in json.loads(out)] == ["kept"], out
        code, out = cli("runs", "delete", "kept", "--yes", "--store", db)
        assert code == 1 and "is read-only here" in out and "nothing was written" in out, out
        assert out.count("\n") == 1
        code, out = cli("train", "--algo", "dqn", "--steps", "100", "--store", db)
        assert code == 1 and "is read-only here" in out, out
    assert sorted(p.name for p in folder.iterdir()) == ["s.db"]
    with Store.open(str(folder / "s.db")) as store:
        assert [r.name for r in store.list_runs()] == ["kept"]

"""`navrl export checkpoint`: each format loaded back independently, its sidecar, parity, bad input."""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch
from gymnasium.utils import seeding

import navrl.export
import navrl.outputs
from navrl.checkpoints import load_policy_weights, make_learner
from navrl.config import RunConfig, from_dict
from navrl.export import Parity, policy_from_state_dict
from navrl.sim.env import NavSim
from navrl.sim.swingup import VecSwingUpEnv
from navrl.store import Store
from tests.helpers import TINY, cli, full_disk, stored_run

# torch 2.13 deprecates torch.jit (it still works); the TorchScript format uses it.
pytestmark = pytest.mark.filterwarnings("ignore:`torch\\.jit:DeprecationWarning")


RUNS = {"dqn": "dq", "td3": "td"}
SWINGUP_RUNS = {"dqn": "swing-dq", "td3": "swing-td"}
HISTORY_RUNS = {"dqn": "hist-dq", "td3": "hist-td"}
SUFFIX = {"onnx": ".onnx", "torchscript": ".pt", "state-dict": ".pth"}
V_MAX_MPS, OMEGA_MAX_RADPS = 0.5, 2.0  # the defaults of sim.robot


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> str:
    """A store with a finished tiny run of each algorithm (stored without training: export
    needs checkpoints, not a trained policy) and a run that was never trained."""
    folder = tmp_path_factory.mktemp("export-store")
    config = folder / "tiny.toml"
    config.write_text(TINY)
    url = str(folder / "runs.db")
    for algo, name in RUNS.items():
        stored_run(url, algo=algo, steps=400, config=config, name=name)
    for algo, name in SWINGUP_RUNS.items():
        stored_run(url, algo=algo, steps=400, name=name, env="swingup", overrides=["train.eval_episodes=1"])
    for algo, name in HISTORY_RUNS.items():
        stored_run(
            url, algo=algo, steps=400, config=config, name=name, overrides=["sim.observation.history=3"]
        )
    assert cli("create", "--name", "untrained", "--store", url)[0] == 0
    return url


def env_observations(cfg: RunConfig, n_steps: int = 40, robots: int = 4) -> np.ndarray:
    """Observations of seeded random-action episodes in the run's world (not the export's sampler)."""
    sim = NavSim(cfg.sim, robots)
    try:
        rng = np.random.default_rng(5)
        for i in range(robots):
            sim.rngs[i] = seeding.np_random(100 + i)[0]
        sim.reset_robots(list(range(robots)))
        chunks = []
        for _ in range(n_steps):
            chunks.append(sim.observations())
            if cfg.algo == "dqn":
                actions = rng.integers(0, sim.actions.space.n, robots)
            else:
                actions = rng.uniform(-1, 1, (robots, 2)).astype(np.float32)
            _, _, terminated, truncated, _ = sim.step(actions)
            ended = np.flatnonzero(terminated | truncated).tolist()
            if ended:
                sim.reset_robots(ended)
        return np.concatenate(chunks).astype(np.float32)
    finally:
        sim.close()


def reference(db: str, name: str, obs: np.ndarray) -> dict[str, np.ndarray]:
    """The stored best policy and the env's own action map on ``obs``."""
    with Store.open(db) as st:
        run = st.get_run(name)
        ckpt = st.find_checkpoint(run.id, "best")
        blob = st.load_checkpoint(ckpt, "weights")
    cfg = from_dict(RunConfig, run.config)
    sim = NavSim(cfg.sim, 1)
    try:
        learner = make_learner(cfg, sim.observation_space, sim.actions.space)
        load_policy_weights(learner, blob)
        action = learner.act(obs, explore=False)
        v, w = sim.actions.commands(action)
        with torch.inference_mode():
            raw = learner.policy(torch.from_numpy(obs)).numpy()
        return {
            "command": np.stack((v, w), axis=1),
            "action": action,
            "raw": raw,
            "table": sim.actions.table(),
        }
    finally:
        sim.close()


def run_exported(path: Path, fmt: str, algo: str, obs: np.ndarray) -> dict[str, np.ndarray]:
    """Load the file as a user would, without navrl's loaders (but for the module rebuild)."""
    names = ["command", "action", "q_values"] if algo == "dqn" else ["command", "action"]
    if fmt == "onnx":
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        assert [i.name for i in session.get_inputs()] == ["obs"]
        assert session.get_inputs()[0].shape == ["batch", obs.shape[1]]
        assert [o.name for o in session.get_outputs()] == names
        return dict(zip(names, session.run(names, {"obs": obs}), strict=True))
    if fmt == "torchscript":
        module = torch.jit.load(str(path))
    else:
        payload = torch.load(path, weights_only=True)
        assert payload["algo"] == algo and payload["obs_size"] == obs.shape[1]
        module = policy_from_state_dict(payload)
    with torch.inference_mode():
        outputs = module(torch.from_numpy(obs))
    return {name: out.numpy() for name, out in zip(names, outputs, strict=True)}


@pytest.mark.parametrize("history", [1, 3])
@pytest.mark.parametrize("fmt", ["onnx", "torchscript", "state-dict"])
@pytest.mark.parametrize("algo", ["dqn", "td3"])
def test_export_matches_the_policy_and_the_env_action_map(
    db: str, tmp_path: Path, algo: str, fmt: str, history: int
) -> None:
    name = RUNS[algo] if history == 1 else HISTORY_RUNS[algo]
    path = tmp_path / f"nav{SUFFIX[fmt]}"
    code, out = cli("export", "checkpoint", name, "--format", fmt, "-o", str(path), "--store", db)
    assert code == 0, out
    assert "parity on 1,000 env observations: max |Δcommand|" in out
    if algo == "dqn":
        assert "discrete actions identical 1000/1000" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([path.name, path.name + ".json"])

    with Store.open(db) as st:
        run = st.get_run(name)
        ckpt = st.find_checkpoint(run.id, "best")
    cfg = from_dict(RunConfig, run.config)
    obs = env_observations(cfg)
    ref = reference(db, name, obs)
    got = run_exported(path, fmt, algo, obs)
    assert got["command"].dtype == np.float32 and got["command"].shape == (len(obs), 2)
    assert np.abs(got["command"] - ref["command"]).max() <= 1e-5
    if algo == "dqn":
        assert got["action"].dtype == np.int64
        np.testing.assert_array_equal(got["action"], ref["action"])
        np.testing.assert_allclose(got["q_values"], ref["raw"], atol=1e-5, rtol=0)
        table = np.array(ref["table"], dtype=np.float32)
        # Every command is a row of the action table: the one the action indexes.
        np.testing.assert_array_equal(got["command"], table[got["action"]])
    else:
        np.testing.assert_allclose(got["action"], ref["raw"], atol=1e-5, rtol=0)
        assert np.all(np.abs(got["action"]) <= 1.0)
        assert np.all((got["command"][:, 0] >= 0.0) & (got["command"][:, 0] <= V_MAX_MPS))
        assert np.all(np.abs(got["command"][:, 1]) <= OMEGA_MAX_RADPS)

    sidecar = json.loads((tmp_path / f"{path.name}.json").read_text())
    assert sidecar["format"] == "navrl-export" and sidecar["format_version"] == 1
    assert sidecar["file"] == path.name
    assert sidecar["file_format"] == fmt
    assert sidecar["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert sidecar["run"] == {"id": run.id, "name": name, "seed": run.seed}
    assert sidecar["checkpoint"] == {"id": ckpt.id, "step": ckpt.step, "kind": "best"}
    assert sidecar["algo"] == algo and sidecar["world"] == "boxes"
    assert sidecar["navrl_version"] == navrl.__version__
    assert sidecar["onnx_opset"] == (navrl.export.ONNX_OPSET if fmt == "onnx" else None)
    assert sidecar["control_period_s"] == 0.1
    layout = sidecar["observation"]
    assert layout["size"] == obs.shape[1] == sidecar["inputs"][0]["shape"][1]
    assert layout["lidar_beams"] == len(layout["lidar_beam_angles_rad"]) == cfg.sim.lidar.n_beams
    assert layout["lidar_max_range_m"] == cfg.sim.lidar.max_range_m
    assert [o["name"] for o in sidecar["outputs"]] == list(got)
    assert sidecar["inputs"][0]["name"] == "obs"
    if algo == "dqn":
        assert sidecar["action"]["kind"] == "discrete"
        assert [(r["v_mps"], r["omega_radps"]) for r in sidecar["action"]["table"]] == ref["table"]
        assert sidecar["parity"]["discrete_actions_identical"] == 1000
    else:
        assert sidecar["action"]["kind"] == "continuous"
        assert sidecar["action"]["v_max_mps"] == V_MAX_MPS
        assert sidecar["action"]["omega_max_radps"] == OMEGA_MAX_RADPS
        assert sidecar["parity"]["discrete_actions_identical"] is None
    assert sidecar["parity"]["observations"] == 1000
    assert 0 <= sidecar["parity"]["max_abs_command_diff"] <= 1e-5
    assert "+inf -> 1.0" in sidecar["invalid_input"]["lidar"]
    assert "[0, 0]" in sidecar["invalid_input"]["command"]
    assert layout["history"] == history and layout["size"] == history * layout["frame_size"]
    check_invalid_inputs(  # with history the scan of every frame
        lambda o: run_exported(path, fmt, algo, o),
        obs,
        layout["fields"]["lidar"],
        frames=history,
        frame_size=layout["frame_size"],
    )


def check_invalid_inputs(
    run, obs: np.ndarray, lidar: list[int], frames: int = 1, frame_size: int = 0
) -> None:
    """What a laser driver reports beside the env's ranges: inf for no return, NaN for invalid;
    with frame history in the scan of each of ``frames`` frames (``frame_size`` values apart)."""
    start, stop = lidar
    base = obs[:6].copy()
    for j in range(1, frames):  # an older frame's scan alone: cleaned as the newest one is
        offset = j * frame_size

        def older(values: float, offset: int = offset) -> np.ndarray:
            out = base.copy()
            out[:, offset + start : offset + stop] = values
            return out

        for bad, good in ((np.inf, 1.0), (np.nan, 0.0), (-np.inf, 0.0), (7.5, 1.0), (-2.0, 0.0)):
            got, want = run(older(bad)), run(older(good))
            for name in got:
                np.testing.assert_array_equal(got[name], want[name], err_msg=f"frame {j}: {bad}, {name}")

    def with_lidar(values: float | np.ndarray) -> np.ndarray:
        out = base.copy()
        out[:, start:stop] = values
        return out

    def same(a: np.ndarray, b: np.ndarray) -> None:
        got, want = run(a), run(b)
        assert all(np.isfinite(got["command"]).all() for got in (got, want))
        for name in got:
            np.testing.assert_array_equal(got[name], want[name], err_msg=name)

    same(with_lidar(np.inf), with_lidar(1.0))  # no return: max range (DQN: the same action)
    same(with_lidar(np.nan), with_lidar(0.0))  # invalid: an obstacle at zero range
    same(with_lidar(-np.inf), with_lidar(0.0))
    mixed = base.copy()
    mixed[:, start:stop:4] = np.inf
    mixed[:, start + 1 : stop : 4] = np.nan
    mixed[:, start + 2 : stop : 4] = 7.5
    mixed[:, start + 3 : stop : 4] = -2.0
    clean = np.clip(np.nan_to_num(mixed, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    clean[:, stop:] = base[:, stop:]
    same(mixed, clean)
    # A NaN among the other features cannot be cleaned: the command is [0, 0], stop.
    broken = base.copy()
    broken[:, stop] = np.nan
    command = run(broken)["command"]
    assert command.dtype == np.float32
    np.testing.assert_array_equal(command, np.zeros((len(base), 2), np.float32))


@pytest.mark.parametrize("fmt", ["onnx", "torchscript", "state-dict"])
@pytest.mark.parametrize("algo", ["dqn", "td3"])
def test_a_swingup_policy_exports_as_observation_to_force(
    db: str, tmp_path: Path, algo: str, fmt: str
) -> None:
    name = SWINGUP_RUNS[algo]
    path = tmp_path / f"swing{SUFFIX[fmt]}"
    code, out = cli("export", "checkpoint", name, "--format", fmt, "-o", str(path), "--store", db)
    assert code == 0, out
    assert "parity on 1,000 env observations" in out

    with Store.open(db) as st:
        run = st.get_run(name)
        blob = st.load_checkpoint(st.find_checkpoint(run.id, "best"), "weights")
    cfg = from_dict(RunConfig, run.config)
    env = VecSwingUpEnv(4, cfg.swingup)
    try:  # seeded random-force episodes: states the export's own sampler did not pick
        rng = np.random.default_rng(11)
        obs, _ = env.reset(seed=200)
        chunks = []
        for _ in range(60):
            chunks.append(obs)
            obs, *_ = env.step(np.array([env.single_action_space.sample() for _ in range(4)]))
            env.single_action_space.seed(int(rng.integers(1 << 30)))
        obs = np.concatenate(chunks).astype(np.float32)
        learner = make_learner(cfg, env.single_observation_space, env.single_action_space)
    finally:
        env.close()
    load_policy_weights(learner, blob)
    action = learner.act(obs, explore=False)
    force = cfg.swingup.plant.force_max_n
    if algo == "dqn":
        want = np.asarray(cfg.swingup.discrete_forces_n)[action]
    else:
        want = np.clip(action.reshape(-1), -1.0, 1.0) * force
    got = run_exported(path, fmt, algo, obs)
    assert got["command"].dtype == np.float32 and got["command"].shape == (len(obs), 1)
    assert np.abs(got["command"][:, 0] - want).max() <= 1e-5
    assert np.all(np.abs(got["command"]) <= force)
    if algo == "dqn":
        np.testing.assert_array_equal(got["action"], action)
    broken = obs[:3].copy()
    broken[:, 4] = np.nan  # a NaN angular rate: no force, never a NaN one
    np.testing.assert_array_equal(
        run_exported(path, fmt, algo, broken)["command"], np.zeros((3, 1), np.float32)
    )

    sidecar = json.loads((tmp_path / f"{path.name}.json").read_text())
    assert sidecar["env"] == "swingup" and "world" not in sidecar
    assert sidecar["plant"]["force_max_n"] == force and sidecar["control_period_s"] == 0.02
    assert sidecar["outputs"][0]["shape"] == ["batch", 1] and "force" in sidecar["outputs"][0]["meaning"]
    fields = sidecar["observation"]["fields"]
    assert list(fields) == ["x_m", "x_dot_mps", "sin_theta", "cos_theta", "theta_dot_radps"]
    assert sidecar["observation"]["size"] == obs.shape[1] == 5
    assert "lidar" not in sidecar["invalid_input"]
    if algo == "dqn":
        table = [row["force_n"] for row in sidecar["action"]["table"]]
        assert table == list(cfg.swingup.discrete_forces_n)
    else:
        assert sidecar["action"]["centre"] == [0.0] and sidecar["action"]["half_range"] == [force]
        assert sidecar["action"]["force_max_n"] == force


def test_a_state_dict_file_of_an_earlier_version_still_loads(db: str, tmp_path: Path) -> None:
    """Files written before the swing-up named the table ``table_A2`` and stored the TD3
    scaling as v_min_mps, v_max_mps and omega_max_radps."""
    obs = env_observations(from_dict(RunConfig, Store.open(db).get_run("dq").config))[:50]
    for algo, name in RUNS.items():
        path = tmp_path / f"{name}.pth"
        assert (
            cli("export", "checkpoint", name, "--format", "state-dict", "-o", str(path), "--store", db)[0]
            == 0
        )
        payload = torch.load(path, weights_only=True)
        old = {k: v for k, v in payload.items() if k not in ("command_names", "centre", "half_range")}
        old["lidar"] = payload["lidar"][0]  # one [start, stop]: the scan of the newest frame
        old["format"] = "navrl-export-state-dict-1"
        if algo == "dqn":
            old["state_dict"] = {
                ("table_A2" if k == "table_AC" else k): v for k, v in payload["state_dict"].items()
            }
        else:
            old |= {"v_min_mps": 0.0, "v_max_mps": V_MAX_MPS, "omega_max_radps": OMEGA_MAX_RADPS}
        with torch.inference_mode():
            then = policy_from_state_dict(old)(torch.from_numpy(obs))
            now = policy_from_state_dict(payload)(torch.from_numpy(obs))
        for a, b in zip(then, now, strict=True):
            np.testing.assert_array_equal(a.numpy(), b.numpy())


def test_default_output_name_and_json(db: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    code, out = cli(
        "export", "checkpoint", "dq", "--checkpoint", "last", "--format", "torchscript", "--store", db
    )
    assert code == 0, out
    assert "wrote dq-400.pt (torchscript" in out and "dq-400.pt.json" in out
    assert (tmp_path / "dq-400.pt").is_file() and (tmp_path / "dq-400.pt.json").is_file()

    code, out = cli("export", "checkpoint", "td", "--format", "state-dict", "--store", db, "--json")
    assert code == 0, out
    data = json.loads(out)
    assert data["path"] == "td-400.state-dict.pt" and data["checkpoint"]["step"] == 400
    assert data["parity"]["max_abs_command_diff"] <= 1e-5
    assert json.loads((tmp_path / "td-400.state-dict.pt.json").read_text())["sha256"] == data["sha256"]


def assert_one_line_failure(code: int, out: str, *needles: str) -> None:
    assert code == 1, out
    assert "Traceback" not in out
    assert len(out.strip().splitlines()) == 1, out
    for needle in needles:
        assert needle in out, out


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["nope"], "nope"),
        (["untrained"], "no checkpoint yet"),
        (["untrained", "--checkpoint", "last"], "no checkpoint yet"),
        (["dq", "--checkpoint", "soon"], "use best, last or a step number"),
        (["dq", "--checkpoint", "123"], "no checkpoint at step 123"),
        (["dq", "--format", "tflite"], "--format must be one of onnx, torchscript, state-dict"),
    ],
)
def test_bad_run_checkpoint_or_format(db: str, tmp_path: Path, args: list[str], needle: str) -> None:
    code, out = cli("export", "checkpoint", *args, "-o", str(tmp_path / "nav.onnx"), "--store", db)
    assert_one_line_failure(code, out, needle)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("fmt", "name"), [("onnx", "p.txt"), ("onnx", "p.pt"), ("torchscript", "p.onnx")])
def test_an_output_named_for_another_kind_of_file_is_refused(
    db: str, tmp_path: Path, fmt: str, name: str
) -> None:
    code, out = cli("export", "checkpoint", "dq", "--format", fmt, "-o", str(tmp_path / name), "--store", db)
    assert_one_line_failure(code, out, "name it *.onnx" if fmt == "onnx" else "name it *.pt or *.pth")
    assert list(tmp_path.iterdir()) == []


def test_unwritable_output_paths(db: str, tmp_path: Path) -> None:
    a_file = tmp_path / "file.txt"
    a_file.write_text("")
    for output, needle in [
        (tmp_path / "missing" / "nav.pt", "does not exist"),
        (a_file / "nav.pt", "is not a directory"),
        (tmp_path, "is a directory"),
    ]:
        code, out = cli(
            "export", "checkpoint", "dq", "--format", "torchscript", "-o", str(output), "--store", db
        )
        assert_one_line_failure(code, out, "cannot write", needle)
    assert list(tmp_path.iterdir()) == [a_file]


def test_outputs_that_would_replace_the_store_a_device_or_hit_a_folder_fail_first(
    db: str, tmp_path: Path
) -> None:
    old = tmp_path / "y.onnx"
    old.write_text("the previous model")
    (tmp_path / "y.onnx.json").mkdir()  # the sidecar's name is taken by a directory
    outputs = [
        (db, "the command uses that file itself"),
        (f"{db}-wal", "the command uses that file itself"),
        (str(old), "y.onnx.json: it is a directory"),
        (f"{tmp_path}/x.onnx/", "a name ending in '/'"),
    ]
    if Path("/dev/null").exists():
        outputs.append(("/dev/null", "not a regular file (a character device)"))
    for output, needle in outputs:
        code, out = cli("export", "checkpoint", "dq", "-o", output, "--store", db)
        assert_one_line_failure(code, out, "cannot write", needle)
    assert old.read_text() == "the previous model"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["y.onnx", "y.onnx.json"]
    with Store.open(db) as st:
        assert st.get_run("dq").name == "dq"


def test_exported_files_get_the_mode_of_new_files(db: str, tmp_path: Path) -> None:
    target = str(tmp_path / "a.pt")
    old = os.umask(0o022)
    try:
        code, out = cli("export", "checkpoint", "td", "--format", "torchscript", "-o", target, "--store", db)
    finally:
        os.umask(old)
    assert code == 0, out
    for name in ("a.pt", "a.pt.json"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o644


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder(db: str, tmp_path: Path) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        code, out = cli(
            "export", "checkpoint", "dq", "--format", "torchscript", "-o", str(folder / "a.pt"), "--store", db
        )
        assert_one_line_failure(code, out, "cannot write", "ermission denied")
        assert list(folder.iterdir()) == []
    finally:
        folder.chmod(0o700)


def test_a_failing_write_leaves_no_file(db: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A write that fails at the last step (here the rename) leaves neither file nor temporary."""

    def full_disk(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(navrl.outputs.os, "replace", full_disk)
    code, out = cli(
        "export", "checkpoint", "td", "--format", "torchscript", "-o", str(tmp_path / "a.pt"), "--store", db
    )
    assert_one_line_failure(code, out, "cannot write", "No space left on device")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("fmt", "name"), [("torchscript", "a.pt"), ("state-dict", "a.pt"), ("onnx", "a.onnx")]
)
def test_a_full_disk_is_one_line_and_leaves_nothing(db: str, tmp_path: Path, fmt: str, name: str) -> None:
    """Onto a real full disk (torch's own file writer aborted the process there, or raised)."""
    with full_disk(tmp_path / "disk") as disk:
        code, out = cli("export", "checkpoint", "dq", "--format", fmt, "-o", str(disk / name), "--store", db)
        assert_one_line_failure(code, out, "cannot write", "No space left on device")
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]


def test_missing_onnx_packages_name_the_extra(
    db: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # makes `import onnxruntime` fail
    code, out = cli(
        "export", "checkpoint", "dq", "--format", "onnx", "-o", str(tmp_path / "a.onnx"), "--store", db
    )
    assert_one_line_failure(code, out, "pip install 'navrl[export]'")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("algo", ["dqn", "td3"])
def test_parity_check_fails_when_the_exported_model_differs(
    db: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, algo: str
) -> None:
    """Corrupt the module before it is exported: the check must catch it and write nothing."""
    original = navrl.export.command_policy

    def corrupted(*args):
        module = original(*args)
        with torch.no_grad():  # negate the output layer: argmax becomes argmin, the action flips
            for param in list(module.parameters())[-2:]:
                param.neg_()
        return module

    monkeypatch.setattr(navrl.export, "command_policy", corrupted)
    code, out = cli(
        "export",
        "checkpoint",
        RUNS[algo],
        "--format",
        "torchscript",
        "-o",
        str(tmp_path / "a.pt"),
        "--store",
        db,
    )
    assert_one_line_failure(code, out, "parity check failed, nothing written", "max |Δcommand|")
    if algo == "dqn":
        assert "identical 1000/1000" not in out
    assert list(tmp_path.iterdir()) == []


def test_parity_is_not_ok_with_nan() -> None:
    nan = float("nan")
    assert not Parity(
        observations=3, max_abs_command_diff=nan, max_abs_raw_diff=0.0, actions_identical=None
    ).ok
    assert not Parity(observations=3, max_abs_command_diff=0.0, max_abs_raw_diff=0.0, actions_identical=2).ok
    assert Parity(observations=3, max_abs_command_diff=1e-6, max_abs_raw_diff=0.0, actions_identical=3).ok

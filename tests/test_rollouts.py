"""Rollout datasets: only successful episodes are kept, the file round-trips by replay, bad files are
refused, planner demonstrations are resumable."""

import json

import numpy as np
import pytest

from drip_lite.rollouts import collect_rollouts, demonstration_arrays, load_rollouts, plan_demonstrations
from drip_lite.scenes import generate_scenes


class WidePrior:
    """A stand-in for the SAC prior: N(0, 0.6^2) per dimension, whatever the observation."""

    def prior(self, obs):
        n = len(obs["target"])
        return np.zeros((n, 2)), np.full((n, 2), 0.6)


@pytest.fixture(scope="module")
def scenes():
    return [s for s in generate_scenes(30, seed=4, split="test") if s.level == "normal"][:6]


@pytest.fixture(scope="module")
def collected(scenes, tmp_path_factory):
    path = tmp_path_factory.mktemp("roll") / "r.npz"
    summary = collect_rollouts(WidePrior(), scenes, path, rollouts_per_scene=6, seed=3, progress=False)
    return path, summary


def test_collection_keeps_some_but_not_all_episodes(collected, scenes):
    _, summary = collected
    assert 0 < summary["episodes"] < 6 * len(scenes)
    assert sum(summary["successes"].values()) == summary["episodes"]


def test_rollout_file_round_trips_and_every_kept_episode_parks_on_replay(collected, scenes):
    path, summary = collected
    ds = load_rollouts(path, scenes, check=True)  # raises if a replayed episode does not park
    assert len(ds["action"]) == summary["pairs"]
    assert ds["done"].sum() == summary["episodes"]
    assert ds["bev"].shape == (summary["pairs"], 32, 32) and ds["next_lidar"].shape == (summary["pairs"], 36)
    # the next observation of a step is the observation of the following step within an episode
    same_ep = ds["episode"][1:] == ds["episode"][:-1]
    np.testing.assert_array_equal(ds["next_target"][:-1][same_ep], ds["target"][1:][same_ep])
    np.testing.assert_allclose(ds["sigma_rl"], 0.6, rtol=1e-6)  # stored as float32
    assert np.all(np.abs(ds["action"]) <= 1)


def test_a_rollout_file_replayed_on_other_scenes_is_refused(collected):
    path, _ = collected
    others = [s for s in generate_scenes(30, seed=99, split="test") if s.level == "normal"][:6]
    with pytest.raises(ValueError, match="do not park on replay"):
        load_rollouts(path, others, check=True)


def test_missing_or_foreign_rollout_files_are_refused(tmp_path, scenes):
    with pytest.raises(FileNotFoundError, match="collect"):
        load_rollouts(tmp_path / "none.npz", scenes)
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a rollout file"):
        load_rollouts(tmp_path / "x.npz", scenes)


def test_planner_demonstrations_resume_without_replanning(scenes, tmp_path):
    out = tmp_path / "demos.json"
    first = plan_demonstrations(scenes, out, indices=[0, 1], progress=False)
    assert set(first["plans"]) | {str(i) for i in first["failed"]} == {"0", "1"}
    data = json.loads(out.read_text())
    data["seconds"]["0"] = -1.0  # a marker: scene 0 must not be planned again
    out.write_text(json.dumps(data))
    second = plan_demonstrations(scenes, out, indices=[0, 1, 2], progress=False)
    assert second["seconds"]["0"] == -1.0 and "2" in second["seconds"]


def test_truncated_text_pickled_or_inconsistent_rollout_files_are_refused_with_a_message(
    collected, scenes, tmp_path
):
    path, _ = collected
    raw = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    (tmp_path / "text.npz").write_text("not an npz")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    (tmp_path / "obj.npy").rename(tmp_path / "obj.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(tmp_path / "short.npz", **{**arrays, "action": arrays["action"][:-3]})
    cases = {
        "cut.npz": "could not be read as a .npz archive",
        "text.npz": "is not an .npz archive of plain numeric arrays",
        "obj.npz": "is not an .npz archive of plain numeric arrays",
        "short.npz": r"is inconsistent: .*'action': \d+",
    }
    for name, message in cases.items():
        with pytest.raises(ValueError, match=message) as e:
            load_rollouts(tmp_path / name, scenes)
        assert "allow_pickle" not in str(e.value), name


# ------------------------------------------------------------------------- marked files (issue 22)
@pytest.fixture(scope="module")
def marked(scenes, tmp_path_factory):
    path = tmp_path_factory.mktemp("roll") / "marked.npz"
    summary = collect_rollouts(
        WidePrior(), scenes, path, rollouts_per_scene=6, seed=3, progress=False, keep_failures=True
    )
    return path, summary


def test_a_marked_file_keeps_every_episode_with_its_success_flag_and_termination(collected, marked, scenes):
    from drip_lite.env import SUCCESS, TIMEOUT

    (plain_path, plain), (path, summary) = collected, marked
    assert summary["episodes"] == 6 * len(scenes) and summary["keep_failures"] is True
    assert summary["failed_episodes"] == summary["episodes"] - plain["episodes"] > 0
    assert summary["successes"] == plain["successes"]  # the same draws: keeping failures changes nothing else
    with np.load(plain_path) as z:
        assert "success" not in z.files and "termination" not in z.files  # an unmarked file is as before
    ds = load_rollouts(path, scenes, check=True)  # every replay ends as the file marks it
    plain_ds = load_rollouts(plain_path, scenes)
    assert ds["success"].dtype == bool and (ds["success"] == (ds["termination"] == SUCCESS)).all()
    np.testing.assert_array_equal(ds["action"][ds["success"]], plain_ds["action"])
    last = np.r_[ds["episode"][1:] != ds["episode"][:-1], True]
    np.testing.assert_array_equal(ds["done"], (last & (ds["termination"] != TIMEOUT)).astype(np.float32))
    assert (ds["done"][~last] == 0).all()
    # a mark that does not match the replay is refused
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    first_fail = int(np.flatnonzero(~arrays["success"])[0])
    ep = arrays["episode"] == arrays["episode"][first_fail]
    wrong = arrays["termination"].copy()
    wrong[ep] = TIMEOUT if wrong[first_fail] != TIMEOUT else 2
    np.savez(path.parent / "wrong.npz", **{**arrays, "termination": wrong})
    with pytest.raises(ValueError, match="do not end on replay as the file marks them"):
        load_rollouts(path.parent / "wrong.npz", scenes)
    np.savez(path.parent / "half.npz", **{k: v for k, v in arrays.items() if k != "success"})
    with pytest.raises(ValueError, match="expected both"):
        load_rollouts(path.parent / "half.npz", scenes)


def test_a_rollout_file_with_failures_is_refused_by_the_il_methods_and_accepted_marked_by_the_critic_row(
    marked, scenes
):
    import sys
    from pathlib import Path

    from drip_lite import diffusion as D

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_diffusion import fake_sac

    path, summary = marked
    arr = load_rollouts(path, scenes)
    data = D.TransitionData.from_arrays({k: v for k, v in arr.items() if k != "summary"})
    assert data.failed_pairs == int((~arr["success"]).sum()) > 0
    cfg = D.DiffusionConfig(max_steps=2, batch_size=16, hidden=32)
    for method in ("dp", "dp_rlinit", "drip_il", "prior_init_only", "bc_gauss"):
        with pytest.raises(ValueError, match=f"'{method}' imitates its dataset's actions"):
            D.train(method, data, cfg, sac=fake_sac(), progress=False)
    res = D.train("drip_rl", data, cfg, sac=fake_sac(), progress=False)
    assert res.info["failed_pairs"] == data.failed_pairs and res.info["n_pairs"] == summary["pairs"]
    assert np.isfinite(res.history["loss_critic"]).all() and np.isfinite(res.history["loss_dp"]).all()


def test_the_cli_collects_a_marked_file_and_trains_the_bc_row_on_an_unmarked_one(tmp_path, scenes, collected):
    import sys
    from pathlib import Path

    from drip_lite.__main__ import main
    from drip_lite.checkpoints import load_checkpoint, save_checkpoint
    from drip_lite.scenes import save_scenes

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_diffusion import fake_sac

    sac = fake_sac()
    save_checkpoint(tmp_path / "sac.pt", "sac", {k: v for k, v in sac.items() if k != "kind"})
    save_scenes(scenes, tmp_path / "s.json")
    plain, _ = collected
    argv = ["--scenes", str(tmp_path / "s.json"), "--sac", str(tmp_path / "sac.pt"), "--profile", "ci"]
    out = tmp_path / "bc.pt"
    assert main(["train", "--method", "bc_gauss", "--data", str(plain), "--out", str(out), *argv]) == 0
    assert load_checkpoint(out)["kind"] == "bc_gauss"
    marked_out = tmp_path / "m.npz"
    collect = ["collect", "--policy", str(tmp_path / "sac.pt"), "--scenes", str(tmp_path / "s.json")]
    assert main([*collect, "--out", str(marked_out), "--rollouts", "2", "--keep-failures"]) == 0
    with np.load(marked_out) as z:
        assert {"success", "termination"} <= set(z.files)
    drip_il = ["train", "--method", "drip_il", "--data", str(marked_out), "--out", str(tmp_path / "x.pt")]
    assert main([*drip_il, *argv]) == 2  # refused with the message, nothing written
    assert not (tmp_path / "x.pt").exists()


def test_planner_demonstrations_become_a_dataset_with_the_priors_moments_at_each_observation(
    scenes, tmp_path
):
    out = tmp_path / "demos.json"
    doc = plan_demonstrations(scenes, out, indices=[0, 1, 2], progress=False)
    assert doc["plans"], "the planner parks some of these normal scenes"
    d = demonstration_arrays(out, scenes, WidePrior())
    assert d["summary"]["plans"] == d["summary"]["parked_on_replay"] == len(doc["plans"])
    for key, plan in doc["plans"].items():  # each plan's actions, in order, and one done at its end
        rows = d["scene"] == int(key)
        np.testing.assert_allclose(d["action"][rows], np.asarray(plan).reshape(-1, 2), atol=1e-6)
        assert d["done"][rows].tolist() == [0.0] * (rows.sum() - 1) + [1.0]
    np.testing.assert_allclose(d["sigma_rl"], 0.6, rtol=1e-6)
    assert d["bev"].dtype == np.uint8 and d["next_lidar"].shape == (len(d["action"]), 36)
    with pytest.raises(ValueError, match="scenes given"):
        demonstration_arrays(out, scenes[:1], WidePrior())
    with pytest.raises(FileNotFoundError, match="plan_demonstrations"):
        demonstration_arrays(tmp_path / "none.json", scenes, WidePrior())

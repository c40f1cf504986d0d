"""Batched training of several policies gives each member the results of its own separate run."""

import json
from pathlib import Path

import pytest
import torch
from conftest import policy_trainer, write_d4rl_file

from plas.algo.fast.batched import BatchedPolicyTrainer, own_storage
from plas.algo.networks import CVAE
from plas.data.batch import TensorBuffer
from plas.envs.evaluator import Evaluator
from plas.policy import load_policy
from plas.train.batched import compose_members, run_batched
from plas.train.batched import member_overrides as _member_overrides

S, A = 5, 2


def buffer(seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorBuffer.from_arrays(torch.randn(500, S, generator=g), torch.rand(500, A, generator=g) * 2 - 1,
                                    torch.randn(500, generator=g), torch.randn(500, S, generator=g),
                                    (torch.rand(500, generator=g) > 0.9).float(), device="cpu", seed=0)


def member(cvae, mla, seed, epsilon, actor_lr=1e-3):
    torch.manual_seed(seed)
    return policy_trainer(cvae, S, A, hidden=[16, 16], perturbation_hidden=[16, 16], max_latent_action=mla,
                          epsilon=epsilon, actor_lr=actor_lr, critic_lr=1e-3, discount=0.99, tau=0.005,
                          lmbda=0.75)


@pytest.mark.parametrize("epsilon,shared", [(0.0, True), (0.1, False), (0.1, True)])
def test_batched_members_equal_separate_runs(epsilon, shared):
    torch.manual_seed(0)
    cvaes = [CVAE(S, A, 2 * A, [16, 16], 1.0) for _ in range(2)]
    specs = [(0.5, 1, 0), (2.0, 2, 0 if shared else 1), (1.0, 3, 0)]  # (max latent action, seed, cvae)
    separate = [member(cvaes[c], mla, seed, epsilon) for mla, seed, c in specs]
    batched = BatchedPolicyTrainer([member(cvaes[c], mla, seed, epsilon) for mla, seed, c in specs])
    assert batched.shared_decoder is shared
    buf = buffer()
    gens_sep = [torch.Generator().manual_seed(seed) for _, seed, _ in specs]
    gens_bat = [torch.Generator().manual_seed(seed) for _, seed, _ in specs]
    for _ in range(15):
        outs = []
        for t, g in zip(separate, gens_sep, strict=True):
            buf.generator = g
            outs.append(t.update(buf.sample(32)))
        out_b = batched.update(buf.sample_members(gens_bat, 32))
        for k, o in enumerate(outs):
            for key, v in o.items():
                assert out_b[key].shape == (3,)
                assert out_b[key][k].item() == pytest.approx(v.item(), rel=1e-5, abs=1e-6), (k, key)
    batched.sync_optimizers()
    for t, m in zip(separate, batched.members, strict=True):
        for net in ("policy", "policy_target", "critic", "critic_target"):
            for a, b in zip(getattr(t, net).parameters(), getattr(m, net).parameters(), strict=True):
                assert torch.allclose(a, b, atol=1e-6), net
        sd1, sd2 = t.state_dict(), m.state_dict()
        for opt in ("actor_optim", "critic_optim"):
            assert sd1[opt]["state"].keys() == sd2[opt]["state"].keys()
            for i, st in sd1[opt]["state"].items():
                assert torch.allclose(st["exp_avg_sq"], sd2[opt]["state"][i]["exp_avg_sq"], atol=1e-9)
                assert float(st["step"]) == float(sd2[opt]["state"][i]["step"]) == 15
    # members differ from each other (different max latent action / seed), so equality above is not vacuous
    p0, p1 = (list(m.policy.parameters())[0] for m in batched.members[:2])
    assert not torch.allclose(p0, p1)


def test_batched_refuses_incompatible_members():
    cvae = CVAE(S, A, 2 * A, [16, 16], 1.0)
    with pytest.raises(ValueError, match="learning rate"):
        BatchedPolicyTrainer([member(cvae, 1.0, 0, 0.0), member(cvae, 1.0, 1, 0.0, actor_lr=1e-4)])
    with pytest.raises(ValueError, match="perturbation"):
        BatchedPolicyTrainer([member(cvae, 1.0, 0, 0.0), member(cvae, 1.0, 1, 0.1)])
    trained = member(cvae, 1.0, 0, 0.0)
    trained.update(buffer().sample(8))
    with pytest.raises(ValueError, match="fresh"):
        BatchedPolicyTrainer([trained, member(cvae, 1.0, 1, 0.0)])


def _equal_states(a, b) -> bool:
    if torch.is_tensor(a):
        return torch.is_tensor(b) and a.shape == b.shape and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal_states(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_equal_states(x, y) for x, y in zip(a, b, strict=True))
    return a == b


@pytest.mark.parametrize("epsilon", [0.0, 0.1])
def test_a_batched_trainer_rebuilt_from_its_members_checkpoints_continues_exactly(epsilon):
    """A resumed batched policy phase: members loaded from the checkpoints (state_dicts) of a batched trainer
    and stacked again take exactly the steps the original trainer takes next."""
    torch.manual_seed(0)
    cvae = CVAE(S, A, 2 * A, [16, 16], 1.0)
    specs = [(0.5, 1), (2.0, 2), (1.0, 3)]
    buf = buffer()
    original = BatchedPolicyTrainer([member(cvae, mla, seed, epsilon) for mla, seed in specs])
    gens = [torch.Generator().manual_seed(seed) for _, seed in specs]
    for _ in range(10):
        original.update(buf.sample_members(gens, 32))
    original.sync_optimizers()
    saved = [own_storage(m.state_dict()) for m in original.members]
    # other initial weights: everything must come from the checkpoints
    fresh = [member(cvae, mla, seed + 100, epsilon) for mla, seed in specs]
    for m, state in zip(fresh, saved, strict=True):
        m.load_state_dict(state)
    resumed = BatchedPolicyTrainer(fresh)
    gens_resumed = [torch.Generator() for _ in specs]
    for g, g0 in zip(gens_resumed, gens, strict=True):
        g.set_state(g0.get_state())
    for _ in range(10):
        a = original.update(buf.sample_members(gens, 32))
        b = resumed.update(buf.sample_members(gens_resumed, 32))
        assert all(torch.equal(a[key], b[key]) for key in a)
    original.sync_optimizers()
    resumed.sync_optimizers()
    for m, r in zip(original.members, resumed.members, strict=True):
        sa, sb = m.state_dict(), r.state_dict()
        assert _equal_states(sa, sb)
        assert float(sa["actor_optim"]["state"][0]["step"]) == 20
    assert not _equal_states(original.members[0].state_dict(), saved[0])  # the 10 later steps changed it


def test_members_resumed_from_different_steps_are_refused():
    cvae = CVAE(S, A, 2 * A, [16, 16], 1.0)
    buf = buffer()
    one, two = member(cvae, 1.0, 0, 0.0), member(cvae, 2.0, 1, 0.0)
    one.update(buf.sample(8))
    for _ in range(2):
        two.update(buf.sample(8))
    with pytest.raises(ValueError, match="not of one step"):
        BatchedPolicyTrainer([one, two])


class Killed(BaseException):
    """The process ending at once (as under SIGKILL: nothing after it runs in the loop)."""


def test_an_interrupted_batched_phase_resumes_from_the_step_every_member_has(tmp_path, monkeypatch, capsys):
    """A process killed between two members' checkpoints at step 40: member 0 has 40 (and 20 before it),
    member 1 only 20. The same command resumes both from 20 and ends with the uninterrupted run's files:
    the same log rows once each, the same evaluations, the same final weights, bit for bit."""
    from plas.train.run_dir import RunDirectory

    monkeypatch.setenv("PLAS_CVAE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("PLAS_DATA_DIR", str(tmp_path / "datasets"))
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=400, episode_len=100)
    common = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=1",
              "policy.steps=60", "checkpoint.every=20", "eval.every=10", "log.every=10"]
    cfgs, members = compose_members(common, ["policy.max_latent_action=1,2"])
    overrides = [common + m for m in members]
    reference = [tmp_path / "reference" / str(k) for k in range(2)]
    run_batched(cfgs, reference, overrides)
    dirs = [tmp_path / "batched" / str(k) for k in range(2)]
    save = RunDirectory.save_checkpoint

    def killed_at_40(self, state):
        if state["step"] == 40 and self.path == dirs[1]:
            raise Killed
        save(self, state)

    monkeypatch.setattr(RunDirectory, "save_checkpoint", killed_at_40)
    with pytest.raises(Killed):
        run_batched(cfgs, dirs, overrides)
    monkeypatch.setattr(RunDirectory, "save_checkpoint", save)
    assert [torch.load(dirs[0] / "checkpoints" / n)["step"] for n in ("policy.pt", "policy.previous.pt")] == [
        40, 20]
    assert torch.load(dirs[1] / "checkpoints" / "policy.pt")["step"] == 20
    assert not (dirs[1] / "checkpoints" / "policy.previous.pt").exists()
    capsys.readouterr()
    summaries = run_batched(cfgs, dirs, overrides)
    out = capsys.readouterr().out
    assert "resuming from step 20 (the members' checkpoints)" in out
    assert [s["status"] for s in summaries] == ["completed", "completed"]
    for d, ref in zip(dirs, reference, strict=True):
        rows, ref_rows = ([r for r in map(json.loads, (x / "train_log.jsonl").read_text().splitlines())
                           if r["phase"] == "policy"] for x in (d, ref))  # (the reference trained the CVAE)
        assert [r["step"] for r in rows] == list(range(10, 61, 10))
        assert rows == ref_rows  # each step once, the resumed steps' losses exactly the same
        evals, ref_evals = ([r.split(",")[:5] for r in (x / "eval.csv").read_text().splitlines()]
                            for x in (d, ref))
        assert len(evals) == 7 and evals == ref_evals  # (the header, steps 10..60; wall_seconds aside)
        mine, theirs = (torch.load(x / "checkpoints" / "final_policy.pt") for x in (d, ref))
        assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)


def test_members_without_a_common_checkpoint_step_start_again_from_step_0(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PLAS_CVAE_CACHE", str(tmp_path / "cache"))
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=400, episode_len=100)
    common = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=1",
              "policy.steps=40", "checkpoint.every=20"]
    cfgs, members = compose_members(common, ["policy.max_latent_action=1,2"])
    dirs = [tmp_path / "batched" / str(k) for k in range(2)]
    first = run_batched(cfgs, dirs, [common + m for m in members])
    for d in dirs:
        (d / "summary.json").unlink()
    (dirs[1] / "checkpoints" / "policy.pt").unlink()  # member 1: only step 20; member 0: 40 and 20...
    (dirs[0] / "checkpoints" / "policy.previous.pt").unlink()  # ... member 0: only 40
    capsys.readouterr()
    again = run_batched(cfgs, dirs, [common + m for m in members])
    out = capsys.readouterr().out
    assert ("the members' checkpoints have no step in common (member 0: [40]; member 1: [20]): the batched "
            "policy phase starts from step 0") in out
    assert "resuming" not in out
    assert [s["final_return"] for s in again] == [s["final_return"] for s in first]


def test_member_overrides_zip_and_refuse_other_keys():
    assert _member_overrides(["policy.max_latent_action=1,2", "seed=3"]) == [
        ["policy.max_latent_action=1", "seed=3"], ["policy.max_latent_action=2", "seed=3"]]
    with pytest.raises(SystemExit, match="may differ only"):
        _member_overrides(["policy.actor_lr=1,2"])


def test_two_members_of_one_seed_and_settings_are_refused_as_the_same_run():
    with pytest.raises(SystemExit, match=r"^plas-batched: error: members 0 and 2 are the same run "
                                         r"\(seed 0, max latent action 1.0, epsilon 0.0\)$"):
        compose_members(["experiment=debug"], ["seed=0,1,0", "policy.max_latent_action=1,1,1"])


def test_run_batched_writes_ordinary_run_dirs_equal_to_separate_runs(tmp_path, monkeypatch):
    from plas.train.runner import run

    monkeypatch.setenv("PLAS_CVAE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("PLAS_DATA_DIR", str(tmp_path / "datasets"))
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=400, episode_len=100)
    common = ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=1"]
    cfgs, members = compose_members(common, ["policy.max_latent_action=1,2"])
    dirs = [tmp_path / "batched" / str(k) for k in range(2)]
    summaries = run_batched(cfgs, dirs, [common + m for m in members])
    assert [s["status"] for s in summaries] == ["completed", "completed"]
    assert summaries[1]["cvae_reused"] is True  # the second member reuses the first one's CVAE
    alone = run(cfgs[1], tmp_path / "alone")
    for name in (".hydra/config.yaml", ".hydra/overrides.yaml", "eval.csv", "train_log.jsonl", "summary.json",
                 "checkpoints/policy.pt", "checkpoints/final_policy.pt", "policy.pt", "console.log"):
        assert (dirs[1] / name).is_file(), name
    assert "batched policy phase: 2 members" in (dirs[0] / "console.log").read_text()
    s_b = json.loads((dirs[1] / "summary.json").read_text())
    member = load_policy(dirs[1])  # the member's own weights, evaluated as its run's last evaluation was
    assert member.info["max_latent_action"] == 2.0
    assert member.info["settings_digest"] == s_b["settings_digest"]
    info = member.info
    evaluator = Evaluator(info["env_id"], info["eval_episodes"], info["seed"], torch.device("cpu"),
                          info["max_episode_steps"])
    assert float(evaluator(member).mean()) == s_b["final_return"]
    evaluator.close()
    assert s_b["max_latent_action"] == 2.0 and s_b["policy_steps_done"] == 50
    assert s_b["final_return"] == pytest.approx(alone["final_return"], rel=1e-4)
    sizes = [(d / "checkpoints" / "final_policy.pt").stat().st_size for d in (dirs[1], tmp_path / "alone")]
    assert sizes[0] < 1.2 * sizes[1]  # only this member's weights, not the whole stack's storage
    pb = torch.load(dirs[1] / "checkpoints" / "final_policy.pt")
    pa = torch.load(Path(tmp_path / "alone" / "checkpoints" / "final_policy.pt"))
    assert pb.keys() == pa.keys() and all(torch.allclose(pb[k], pa[k], atol=1e-5) for k in pa)
    log_b = [json.loads(x) for x in (dirs[1] / "train_log.jsonl").read_text().splitlines()]
    log_a = [json.loads(x) for x in (tmp_path / "alone" / "train_log.jsonl").read_text().splitlines()]
    pol_b = [r for r in log_b if r["phase"] == "policy"]
    pol_a = [r for r in log_a if r["phase"] == "policy"]
    assert [r["step"] for r in pol_b] == [r["step"] for r in pol_a]
    for rb, ra in zip(pol_b, pol_a, strict=True):
        assert rb["train/critic_loss"] == pytest.approx(ra["train/critic_loss"], rel=1e-4, abs=1e-6)


def test_cli_refuses_members_differing_in_other_settings_with_one_line(tmp_path, capsys):
    from plas.cli.batched import main

    with pytest.raises(SystemExit) as e:
        main(["--members", "seed=0,1", "--members", "cvae.lr=0.1,0.2", "--out", str(tmp_path / "out"),
              "experiment=debug"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "may differ only" in err and "cvae.lr" in err
    assert not (tmp_path / "out").exists()


def test_cli_rerun_trains_only_the_members_not_completed(tmp_path, monkeypatch, capsys):
    from plas.cli.batched import main

    monkeypatch.setenv("PLAS_CVAE_CACHE", str(tmp_path / "cache"))
    data = write_d4rl_file(tmp_path / "hopper_tiny.hdf5", n=400, episode_len=100)
    argv = ["--members", "policy.max_latent_action=1,2", "--out", str(tmp_path / "out"), "experiment=debug",
            "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=1"]
    main(argv)
    first = [json.loads((tmp_path / "out" / str(k) / "summary.json").read_text()) for k in range(2)]
    assert [s["status"] for s in first] == ["completed", "completed"]
    (tmp_path / "out" / "1" / "summary.json").unlink()
    capsys.readouterr()
    main(argv)
    out = capsys.readouterr().out
    assert f"{tmp_path / 'out' / '0'} already completed; skipping" in out
    assert "batched policy phase: 1 members" in out  # only member 1 is trained again
    again = [json.loads((tmp_path / "out" / str(k) / "summary.json").read_text()) for k in range(2)]
    assert again[0] == first[0]
    # The same run again, now as a stack of one member instead of two: equal to float rounding (the stacked
    # matrix products of another shape may round differently), as batched and separate runs are above.
    assert again[1]["final_return"] == pytest.approx(first[1]["final_return"], rel=1e-4)

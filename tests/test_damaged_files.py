"""Damaged files and another run's files. Policy checkpoints, cached and partial CVAEs, summary.json and
train_log rows written by a real tiny run, then emptied, truncated, overwritten with garbage or bit-flipped:
each is detected and never used; the run resumes from the last good state or trains again, with a line saying
what was discarded, and ends with the result of a run that was never damaged (to the bit). A checkpoint of
another run (other settings, seed or data), or one that does not say whose it is, is refused in one line
before anything is written."""

from __future__ import annotations

import json
import random
import shutil
from pathlib import Path

import pytest
import torch
from conftest import write_d4rl_file

from plas.config import compose
from plas.files import DamagedFile, load_torch, read_json, save_torch
from plas.train import cvae_cache
from plas.train.run_dir import TRAIN_LOG, RunRefused
from plas.train.runner import run

KINDS = ("empty", "truncated", "garbage", "bit-flip")


class Stop(Exception):
    """Ends a run from its evaluation hook, as a kill would (the checkpoints written so far stay)."""


def settings_overrides(data: Path, cache: Path) -> list[str]:
    return ["experiment=debug", "dataset=hopper-medium", f"dataset.path={data}", "eval.episodes=1",
            f"cvae_cache_dir={cache}", "policy.steps=40", "eval.every=30", "checkpoint.every=10"]


def settings(data: Path, cache: Path):
    return compose(settings_overrides(data, cache))


def damage(path: Path, kind: str, at: float = 0.5) -> None:
    data = path.read_bytes()
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes(data[: int(len(data) * at)])
    elif kind == "garbage":
        path.write_bytes(random.Random(0).randbytes(len(data)))
    else:  # one bit, at a fraction `at` of the file
        flipped = bytearray(data)
        flipped[int(len(data) * at)] ^= 0x10
        path.write_bytes(bytes(flipped))


def policy_rows(run_dir: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run_dir / TRAIN_LOG).read_text().splitlines()]
    return [r for r in rows if r["phase"] == "policy"]


def final_policy(run_dir: Path) -> dict:
    return torch.load(run_dir / "checkpoints" / "final_policy.pt", weights_only=True)


def same_policy(a: Path, b: Path) -> bool:
    pa, pb = final_policy(a), final_policy(b)
    return pa.keys() == pb.keys() and all(torch.equal(pa[k], pb[k]) for k in pa)


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A completed run, a run stopped at step 30 (checkpoints at 20 and 10), and a CVAE cache holding an
    unfinished CVAE training stopped at step 20 (its checkpoints at 20 and 10)."""
    root = tmp_path_factory.mktemp("made")
    data = write_d4rl_file(root / "hopper_tiny.hdf5", n=300)
    cfg = settings(data, root / "cache")
    run(cfg, root / "done")

    def stop(step, row, index):
        if step == 30:
            raise Stop()

    with pytest.raises(Stop):
        run(cfg, root / "stopped", on_eval=stop)
    train_loop = cvae_cache.train_loop

    def stopping_loop(*args, save, **kwargs):
        def save_then_stop(step):
            save(step)
            if step == 20:
                raise Stop()
        return train_loop(*args, save=save_then_stop, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cvae_cache, "train_loop", stopping_loop)
        with pytest.raises(Stop):
            run(settings(data, root / "partial_cache"), root / "cvae_stopped")
    return root, data


def copy(made, tmp_path: Path, *names: str) -> Path:
    root, _ = made
    for name in names:
        shutil.copytree(root / name, tmp_path / name)
    return tmp_path


def test_every_damage_of_a_checkpoint_is_detected_before_unpickling(made):
    root, _ = made
    for name in ("checkpoints/policy.pt", "checkpoints/policy.previous.pt", "checkpoints/final_policy.pt"):
        load_torch(root / "done" / name)  # intact: loads
    path = root / "done" / "checkpoints" / "policy.pt"
    data = path.read_bytes()
    positions = list(range(0, len(data), 211)) + list(range(len(data) - 150, len(data)))  # and all of the end
    for kind in ("empty", "truncated", "garbage"):
        for at in (0.1, 0.5, 0.999):
            bad = root / f"bad-{kind}-{at}.pt"
            bad.write_bytes(data)
            damage(bad, kind, at)
            with pytest.raises(DamagedFile):
                load_torch(bad)
    bad = root / "bad-flip.pt"
    for i in positions:
        for bit in (0x01, 0x80):
            flipped = bytearray(data)
            flipped[i] ^= bit
            bad.write_bytes(bytes(flipped))
            with pytest.raises(DamagedFile):
                load_torch(bad)


@pytest.mark.parametrize("kind", KINDS)
def test_a_damaged_checkpoint_falls_back_on_the_previous_one(made, tmp_path, capsys, kind):
    root, data = made
    copy(made, tmp_path, "stopped", "cache")
    stopped = tmp_path / "stopped"
    damage(stopped / "checkpoints" / "policy.pt", kind)
    summary = run(settings(data, tmp_path / "cache"), stopped)
    out = capsys.readouterr().out
    assert (
        f"{stopped / 'checkpoints' / 'policy.pt'}: " in out and "discarded (kept as policy.pt.damaged)" in out
    )
    assert "policy phase: resuming from step 10" in out and "policy.previous.pt" in out
    assert summary["status"] == "completed" and same_policy(stopped, root / "done")


def test_with_both_checkpoints_damaged_the_policy_phase_starts_again(made, tmp_path, capsys):
    root, data = made
    copy(made, tmp_path, "stopped", "cache")
    stopped = tmp_path / "stopped"
    damage(stopped / "checkpoints" / "policy.pt", "bit-flip", 0.3)
    damage(stopped / "checkpoints" / "policy.previous.pt", "truncated")
    summary = run(settings(data, tmp_path / "cache"), stopped)
    out = capsys.readouterr().out
    assert out.count("discarded (kept as") == 2 and "the policy phase starts from step 0" in out
    assert "resuming" not in out
    assert summary["status"] == "completed" and same_policy(stopped, root / "done")
    # the stopped run's rows after step 0 were dropped and written again, none twice
    assert policy_rows(stopped) == policy_rows(root / "done")


@pytest.mark.parametrize("kind", ["bit-flip", "garbage"])
def test_a_damaged_cached_cvae_is_trained_again_and_the_next_run_reuses_it(made, tmp_path, capsys, kind):
    root, data = made
    copy(made, tmp_path, "cache")
    [entry] = (tmp_path / "cache").glob("cvae-*[0-9a-f].pt")
    damage(entry, kind)
    cfg = settings(data, tmp_path / "cache")
    summary = run(cfg, tmp_path / "one")
    out = capsys.readouterr().out
    assert f"{entry}: " in out and "discarded (kept as" in out and "training CVAE" in out
    assert summary["status"] == "completed" and summary["cvae_reused"] is False
    assert same_policy(tmp_path / "one", root / "done")  # the CVAE trained again is the same CVAE
    load_torch(entry)  # the new entry is intact
    later = run(cfg, tmp_path / "two")
    assert later["cvae_reused"] is True and "reusing cached CVAE" in capsys.readouterr().out


@pytest.mark.parametrize("kind,resumed_at", [("truncated", 10), ("empty", 10), ("both", None)])
def test_a_damaged_partial_cvae_resumes_from_the_previous_one_or_trains_from_the_start(
    made, tmp_path, capsys, kind, resumed_at
):
    root, data = made
    copy(made, tmp_path, "partial_cache")
    cache = tmp_path / "partial_cache"
    [partial] = cache.glob("cvae-*.partial.pt")
    damage(partial, "truncated" if kind == "both" else kind)
    if kind == "both":
        damage(partial.with_name(partial.name.replace(".partial.", ".partial.previous.")), "garbage")
    summary = run(settings(data, cache), tmp_path / "run")
    out = capsys.readouterr().out
    assert f"{partial}: " in out and "discarded" in out
    assert (f"CVAE phase: resuming from step {resumed_at}" in out) if resumed_at else ("resuming" not in out)
    assert summary["status"] == "completed" and same_policy(tmp_path / "run", root / "done")


def test_a_damaged_summary_is_not_trusted_and_the_run_is_finished_from_its_checkpoint(made, tmp_path, capsys):
    root, data = made
    copy(made, tmp_path, "done", "cache")
    done = tmp_path / "done"
    text = (done / "summary.json").read_text()
    (done / "summary.json").write_text(text.replace('"status": "completed"', '"status":   "completed"'))
    assert read_json(done / "summary.json")  # whitespace is not damage
    (done / "summary.json").write_text(text.replace('"seed": 0', '"seed": 1'))  # a changed value is
    with pytest.raises(DamagedFile):
        read_json(done / "summary.json")
    summary = run(settings(data, tmp_path / "cache"), done)
    out = capsys.readouterr().out
    assert (
        "summary.json: checksum mismatch" in out and "not trusted" in out and "resuming from step 40" in out
    )
    assert (
        summary["status"] == "completed"
        and summary["seed"] == 0
        and read_json(done / "summary.json")["seed"] == 0
    )
    assert same_policy(done, root / "done")


@pytest.mark.parametrize("kind", ["bit-flip", "missing"])
def test_a_completed_run_whose_policy_file_is_damaged_is_finished_again_not_skipped(
    made, tmp_path, capsys, kind
):
    root, data = made
    copy(made, tmp_path, "done", "cache")
    policy = tmp_path / "done" / "policy.pt"
    damage(policy, kind) if kind != "missing" else policy.unlink()
    summary = run(settings(data, tmp_path / "cache"), tmp_path / "done")
    out = capsys.readouterr().out
    assert (
        f"{policy}: " in out
        and "finished again from its checkpoint" in out
        and "already completed" not in out
    )
    assert summary["status"] == "completed" and load_torch(policy)[1]  # rewritten, with its checksum
    assert load_torch(policy)[0].keys() == load_torch(root / "done" / "policy.pt")[0].keys()
    assert same_policy(tmp_path / "done", root / "done")


def test_damaged_train_log_rows_are_discarded_on_resume(made, tmp_path, capsys):
    root, data = made
    copy(made, tmp_path, "stopped", "cache")
    log = tmp_path / "stopped" / TRAIN_LOG
    lines = log.read_text().splitlines()
    assert json.loads(lines[0])["step"] == 10
    lines[0] = lines[0].replace('"step": 10', '"step": 11')  # a changed byte in a row the resume keeps
    log.write_text("\n".join(lines) + '\n{"phase": "policy", "st')  # and half a row: killed while appending
    summary = run(settings(data, tmp_path / "cache"), tmp_path / "stopped")
    assert f"{log}: discarded 2 damaged rows" in capsys.readouterr().out
    assert summary["status"] == "completed"
    # all but the damaged row, once each
    assert policy_rows(tmp_path / "stopped") == policy_rows(root / "done")[1:]


# ---- the wrong run's files -------------------------------------------------------------------------------
@pytest.mark.parametrize("change,says", [
    (["seed=1"], "seed 0 there, 1 here"),
    (["policy.lmbda=0.9"], "settings_digest"),
    (["DATA"], "data_fingerprint"),
])
def test_another_runs_checkpoint_is_refused_before_anything_is_written(made, tmp_path, change, says):
    root, data = made
    copy(made, tmp_path, "stopped")
    stopped = tmp_path / "stopped"
    before = {p: p.read_bytes() for p in stopped.rglob("*") if p.is_file()}
    if change == ["DATA"]:  # the same shapes, other numbers
        other = write_d4rl_file(tmp_path / "other.hdf5", n=300, seed=5)
        cfg = settings(other, root / "cache")
    else:
        cfg = compose([*settings_overrides(data, root / "cache"), *change])
    with pytest.raises(RunRefused) as e:
        run(cfg, stopped)
    message = str(e.value)
    assert "\n" not in message and "belongs to another run" in message and says in message
    assert str(stopped / "checkpoints" / "policy.pt") in message
    assert {p: p.read_bytes() for p in stopped.rglob("*") if p.is_file()} == before


def test_a_checkpoint_that_does_not_say_whose_it_is_is_refused(made, tmp_path):
    root, data = made
    copy(made, tmp_path, "stopped")
    path = tmp_path / "stopped" / "checkpoints" / "policy.pt"
    state, _ = load_torch(path)
    del state["run"]  # as an older plas wrote it
    save_torch(state, path)
    with pytest.raises(RunRefused, match="does not say which run it belongs to"):
        run(settings(data, root / "cache"), tmp_path / "stopped")


def test_a_completed_run_of_other_settings_is_refused_not_returned(made, tmp_path):
    root, data = made
    copy(made, tmp_path, "done")
    with pytest.raises(RunRefused, match="holds a completed run of other settings"):
        run(compose([*settings_overrides(data, root / "cache"), "eval.last_k=3"]), tmp_path / "done")
    assert run(settings(data, root / "cache"), tmp_path / "done")["status"] == "completed"  # its own: skipped


def test_a_completed_run_on_other_data_is_refused_not_returned(made, tmp_path):
    """dataset.path is not in the settings digest: the file's content is compared (its fingerprint)."""
    root, data = made
    copy(made, tmp_path, "done")
    other = write_d4rl_file(tmp_path / "other.hdf5", n=300, seed=5)
    with pytest.raises(RunRefused, match=r"holds a completed run on other data \(data_fingerprint") as e:
        run(settings(other, root / "cache"), tmp_path / "done")
    assert "\n" not in str(e.value) and str(other) in str(e.value)
    shutil.copy(data, tmp_path / "same.hdf5")  # the same content elsewhere is the same run
    assert run(settings(tmp_path / "same.hdf5", root / "cache"), tmp_path / "done")["status"] == "completed"

"""plas-collect reads back its SAC checkpoints and policy files without unpickling them: a zip whose pickled
attributes would run code loads with plas's own values in their place (no code runs), a zip with any other
pickled attribute is refused in one line, and a real checkpoint loads to the same agent SAC.load gives."""

from __future__ import annotations

import base64
import io
import json
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")
from stable_baselines3 import SAC  # noqa: E402

from plas.data.collect.preflight import CollectError  # noqa: E402
from plas.data.collect.record import make_env  # noqa: E402
from plas.data.collect.sac import _save_model, load_sac, quiet_logger  # noqa: E402

ENV, STEPS = "Hopper-v5", 1000
AGENT = {"train_freq": 1, "device": "cpu"}


class Marker:
    """Unpickling this calls open(path, "w"): a file appears (a harmless stand-in for any code)."""

    def __init__(self, path: Path):
        self.path = str(path)

    def __reduce__(self):
        return open, (self.path, "w")


@pytest.fixture(scope="module")
def model_zip(tmp_path_factory) -> Path:
    env = make_env(ENV, STEPS)
    model = SAC("MlpPolicy", env, learning_starts=20, buffer_size=200, batch_size=16, train_freq=1,
                policy_kwargs={"net_arch": [16, 16]}, seed=0, device="cpu", verbose=0)
    model.set_logger(quiet_logger())
    model.learn(40)
    path = tmp_path_factory.mktemp("sac") / "model-40.zip"
    _save_model(model, path)
    env.close()
    return path


def rewrite(src: Path, dst: Path, change) -> Path:
    """A copy of an SB3 zip with its `data` JSON changed by change(dict)."""
    with zipfile.ZipFile(src) as z:
        files = {name: z.read(name) for name in z.namelist()}
    data = json.loads(files["data"])
    change(data)
    files["data"] = json.dumps(data).encode()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, blob in files.items():
            z.writestr(name, blob)
    dst.write_bytes(buf.getvalue())
    return dst


def pickled(obj) -> dict:
    return {":type:": "<class 'x'>", ":serialized:": base64.b64encode(pickle.dumps(obj)).decode()}


def test_a_checkpoint_loads_to_the_agent_sac_load_gives(model_zip):
    ours, theirs = load_sac(model_zip, ENV, STEPS, AGENT), SAC.load(model_zip, device="cpu")
    for (name, a), (_, b) in zip(
        ours.policy.state_dict().items(), theirs.policy.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), name
    obs = np.random.default_rng(0).normal(size=(5, 11)).astype(np.float32)
    np.testing.assert_array_equal(
        ours.predict(obs, deterministic=True)[0], theirs.predict(obs, deterministic=True)[0]
    )
    assert ours.observation_space == theirs.observation_space and ours.action_space == theirs.action_space
    assert ours.train_freq == theirs.train_freq and ours.lr_schedule(1.0) == theirs.lr_schedule(1.0)
    # and with an env, as a resumed run loads it: it goes on training
    env = make_env(ENV, STEPS)
    resumed = load_sac(model_zip, ENV, STEPS, AGENT, env=env)
    resumed.set_logger(quiet_logger())
    resumed.learn(5, reset_num_timesteps=False)
    assert resumed.num_timesteps == 45
    env.close()


def test_pickled_attributes_that_would_run_code_are_never_unpickled(model_zip, tmp_path):
    marker = tmp_path / "ran"

    def poison(data):
        for key in ("policy_class", "observation_space", "lr_schedule", "_last_obs", "ep_info_buffer"):
            data[key] = pickled(Marker(marker))

    bad = rewrite(model_zip, tmp_path / "model-40.zip", poison)
    load_sac(bad, ENV, STEPS, AGENT).predict(np.zeros(11, np.float32))
    assert not marker.exists()
    try:  # SB3's own loader unpickles them: the marker appears (whatever it then makes of an open file)
        SAC.load(bad, device="cpu")
    except Exception:  # noqa: BLE001, S110
        pass
    assert marker.exists()  # the poison is real


def test_any_other_pickled_attribute_is_refused_unread_in_one_line(model_zip, tmp_path):
    marker = tmp_path / "ran"
    bad = rewrite(
        model_zip, tmp_path / "model-40.zip", lambda d: d.update(extra_hook=pickled(Marker(marker)))
    )
    with pytest.raises(CollectError) as e:
        load_sac(bad, ENV, STEPS, AGENT)
    assert str(e.value) == (
        f"{bad}: holds pickled extra_hook, which plas does not rebuild; refused unread (loading "
        "it would run code it names); delete it to train again"
    )
    assert not marker.exists()


def test_a_file_that_is_no_model_is_one_line(tmp_path):
    junk = tmp_path / "model-7.zip"
    junk.write_bytes(b"not a zip")
    with pytest.raises(CollectError, match=rf"^{junk}: not a stable-baselines3 model file \("):
        load_sac(junk, ENV, STEPS, AGENT)

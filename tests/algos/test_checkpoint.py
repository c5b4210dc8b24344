import dataclasses
import json

import pytest
import safetensors.torch
import torch
from trivial_env import PointMassEnv

from uavrl.algos import (
    ALGORITHMS,
    CheckpointError,
    ddpg,
    load_checkpoint_metadata,
    load_policy,
    ppo,
    sac,
    save_checkpoint,
    td3,
)
from uavrl.algos import checkpoint as checkpoint_module
from uavrl.core.policy import Policy

MODULES = {"ddpg": ddpg, "td3": td3, "sac": sac, "ppo": ppo}
SMALL = dict(actor_hidden=(16,), critic_hidden=(16,), normalize_obs=True)


def saved_agent(algo, path, step=0):
    module = MODULES[algo]
    config = ALGORITHMS[algo].config(**SMALL)
    agent = module.make_agent(2, 2, config)
    agent.obs_norm.update(torch.randn(100, 2) * 3 + 1)  # non-trivial normaliser
    save_checkpoint(
        path,
        algo=algo,
        config=config,
        modules=agent.modules(),
        obs_dim=2,
        act_dim=2,
        step=step,
        env_id="test/PointMass-v0",
        env_kwargs={"n": 3},
    )
    return agent


@pytest.mark.parametrize("algo", sorted(MODULES))
def test_round_trip_gives_the_same_actions(algo, tmp_path):
    agent = saved_agent(algo, tmp_path / "ckpt")
    policy = load_policy(tmp_path / "ckpt")
    assert isinstance(policy, Policy)
    obs = torch.randn(7, 2) * 5
    action, state = policy.act(obs, policy.initial_state(7))
    assert state is None and action.shape == (7, 2) and action.abs().max() <= 1
    with torch.no_grad():
        expected = agent.actor.deterministic(agent.obs_norm(obs)).clamp(-1, 1)
    torch.testing.assert_close(action, expected)


def test_checkpoint_layout_and_metadata(tmp_path):
    saved_agent("ddpg", tmp_path / "ckpt", step=123)
    weights = safetensors.torch.load_file(str(tmp_path / "ckpt" / "model.safetensors"))
    assert {"actor.0.weight", "critic.q_net.0.weight", "obs_norm.mean"} <= set(weights)
    meta = load_checkpoint_metadata(tmp_path / "ckpt")
    assert meta["format_version"] == 1 and meta["algo"] == "ddpg" and meta["step"] == 123
    assert meta["env_id"] == "test/PointMass-v0" and meta["env_kwargs"] == {"n": 3}
    assert (meta["obs_dim"], meta["act_dim"]) == (2, 2)
    assert meta["config"]["actor_hidden"] == [16] and meta["config"]["noise"] == "ou"
    assert meta["uavrl_version"]


def test_failed_save_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "ckpt"
    saved_agent("ddpg", path, step=1)

    def broken(file, text):
        file.write_text(text[:10])  # half-written, then the "disk" fails
        raise OSError("disk full")

    monkeypatch.setattr(checkpoint_module, "_write_text", broken)
    with pytest.raises(OSError, match="disk full"):
        saved_agent("ddpg", path, step=2)
    assert load_checkpoint_metadata(path)["step"] == 1
    load_policy(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]  # no temp dirs left behind


def test_failed_rename_restores_the_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "ckpt"
    saved_agent("ddpg", path, step=1)
    real_replace, calls = checkpoint_module.os.replace, []

    def flaky(src, dst):
        calls.append(src)
        if len(calls) == 2:  # moving the new checkpoint into place fails
            raise OSError("interrupted")
        real_replace(src, dst)

    monkeypatch.setattr(checkpoint_module.os, "replace", flaky)
    with pytest.raises(OSError, match="interrupted"):
        saved_agent("ddpg", path, step=2)
    assert load_checkpoint_metadata(path)["step"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]


def test_clear_errors_for_bad_checkpoints(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_policy(tmp_path / "nope")
    path = tmp_path / "ckpt"
    saved_agent("ddpg", path)
    (path / "model.safetensors").rename(tmp_path / "weights")
    with pytest.raises(FileNotFoundError, match="model.safetensors"):
        load_policy(path)
    (tmp_path / "weights").rename(path / "model.safetensors")

    text = (path / "config.json").read_text()
    (path / "config.json").write_text(text[:-20])
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_policy(path)

    meta = json.loads(text)
    meta["config"]["actor_hidden"] = [32]
    (path / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="do not match.*shape mismatch"):
        load_policy(path)

    meta["config"]["actor_hidden"] = [16]
    meta["config"]["normalize_obs"] = False
    (path / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="unexpected.*obs_norm.mean"):
        load_policy(path)

    (path / "config.json").write_text(text)
    (path / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="safetensors"):
        load_policy(path)


class InterruptingEnv(PointMassEnv):
    """Raises KeyboardInterrupt (as Ctrl-C would) on the given env.step call."""

    def __init__(self, interrupt_at: int, **kwargs):
        super().__init__(**kwargs)
        self.calls, self.interrupt_at = 0, interrupt_at

    def step(self, action):
        self.calls += 1
        if self.calls == self.interrupt_at:
            raise KeyboardInterrupt
        return super().step(action)


TINY_DDPG = ddpg.DDPGConfig(
    steps=1_600,
    learning_starts=200,
    batch_size=32,
    actor_hidden=(16,),
    critic_hidden=(16,),
    log_every=400,
    checkpoint_every=400,
)


def test_keyboard_interrupt_saves_a_loadable_checkpoint_and_reraises(tmp_path):
    env = InterruptingEnv(interrupt_at=60, num_envs=8)
    with pytest.raises(KeyboardInterrupt):
        ddpg.train(env, TINY_DDPG, out_dir=tmp_path, progress=False)
    meta = load_checkpoint_metadata(tmp_path / "checkpoint")
    assert meta["step"] == 59 * 8
    load_policy(tmp_path / "checkpoint")
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


@pytest.mark.parametrize("algo", ["ddpg", "ppo"])
def test_resume_continues_the_step_count(algo, tmp_path):
    module = MODULES[algo]
    if algo == "ddpg":
        config = dataclasses.replace(TINY_DDPG, steps=800, save_buffer=True)
    else:
        config = ppo.PPOConfig(
            steps=512,
            rollout_steps=16,
            actor_hidden=(16,),
            critic_hidden=(16,),
            log_every=128,
            checkpoint_every=0,
        )
    first = module.train(
        PointMassEnv(8),
        config,
        out_dir=tmp_path / "a",
        progress=False,
        env_id="test/PointMass-v0",
        env_kwargs={"num_envs": 8},
    )
    assert first.env_steps == config.steps
    longer = dataclasses.replace(config, steps=2 * config.steps)
    second = module.train(
        PointMassEnv(8),
        longer,
        out_dir=tmp_path / "b",
        progress=False,
        resume_from=first.checkpoint,
    )
    assert second.env_steps == 2 * config.steps
    assert second.rows[0]["step"] > config.steps
    assert load_checkpoint_metadata(second.checkpoint)["step"] == 2 * config.steps
    state = torch.load(second.checkpoint / "train_state.pt", weights_only=True)
    assert state["step"] == 2 * config.steps


def test_resume_rejects_another_algorithm(tmp_path):
    saved_agent("sac", tmp_path / "ckpt")
    with pytest.raises(CheckpointError, match="cannot resume ddpg from a sac"):
        ddpg.train(PointMassEnv(4), TINY_DDPG, progress=False, resume_from=tmp_path / "ckpt")


def test_snapshots_are_kept_and_equal_a_run_stopped_there(tmp_path):
    """snapshot_every keeps the weights at each multiple of it (here 4-env steps land on every
    multiple); training with --steps <that step> reproduces a snapshot exactly."""
    config = dataclasses.replace(
        TINY_DDPG, steps=400, checkpoint_every=40, snapshot_every=100, log_every=40
    )
    ddpg.train(PointMassEnv(4), config, out_dir=tmp_path / "long", progress=False)
    snapshots = sorted(p.name for p in (tmp_path / "long" / "snapshots").iterdir())
    # on their own grid, not on the checkpoints' (40, 80, 120, ...)
    assert snapshots == [f"step_{s:09d}" for s in (100, 200, 300, 400)]
    assert not (tmp_path / "long" / "snapshots" / "step_000000200" / "train_state.pt").exists()

    short = dataclasses.replace(config, steps=200, snapshot_every=0)
    ddpg.train(PointMassEnv(4), short, out_dir=tmp_path / "short", progress=False)
    kept = safetensors.torch.load_file(tmp_path / "long/snapshots/step_000000200/model.safetensors")
    again = safetensors.torch.load_file(tmp_path / "short/checkpoint/model.safetensors")
    assert kept.keys() == again.keys()
    assert all(torch.equal(kept[k], again[k]) for k in kept)


def test_snapshots_do_not_wait_for_checkpoints(tmp_path):
    """With checkpoints only at the end (checkpoint_every=0) snapshots still land on their grid."""
    config = dataclasses.replace(TINY_DDPG, steps=400, checkpoint_every=0, snapshot_every=100)
    ddpg.train(PointMassEnv(4), config, out_dir=tmp_path, progress=False)
    snapshots = sorted(p.name for p in (tmp_path / "snapshots").iterdir())
    assert snapshots == [f"step_{s:09d}" for s in (100, 200, 300, 400)]

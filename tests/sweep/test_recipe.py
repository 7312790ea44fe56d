"""The recipe options of issue 16 at the model level: training from a carried state (truncated BPTT),
weight-decay groups, the RWKV-LM/CORL initialisation details, and the config fields of the paper recipe."""
from __future__ import annotations

import math

import pytest
import torch

from drwkv.models import make_model
from drwkv.models.decision import RWKV_NO_DECAY, weight_decay_groups
from modelgen import ACT_DIM, RWKV_KINDS, STATE_DIM, episode, small_model


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("kind", RWKV_KINDS)
def test_consecutive_segments_from_the_carried_state_equal_one_forward_over_the_episode(kind):
    model = small_model(kind)
    states, actions, rtg, timesteps = episode(batch=2, steps=12)
    whole = model(states, actions, rtg, timesteps)
    state, pieces = None, []
    for lo in range(0, 12, 4):
        out, state = model.forward_from(state, states[:, lo:lo + 4], actions[:, lo:lo + 4], rtg[:, lo:lo + 4],
                                        timesteps[:, lo:lo + 4])
        pieces.append(out)
        state = model.carried_state(state, torch.zeros(2, dtype=torch.bool))
    torch.testing.assert_close(torch.cat(pieces, dim=1), whole, rtol=0, atol=1e-11)
    # a segment from the zero state is the plain forward, which the carried state changes
    fresh, _ = model.forward_from(None, states[:, 4:8], actions[:, 4:8], rtg[:, 4:8], timesteps[:, 4:8])
    torch.testing.assert_close(fresh, model(states[:, 4:8], actions[:, 4:8], rtg[:, 4:8], timesteps[:, 4:8]),
                               rtol=0, atol=0)
    assert (fresh - whole[:, 4:8]).abs().max() > 1e-6


@pytest.mark.parametrize("kind", RWKV_KINDS)
def test_carried_state_is_detached_and_reset_rows_are_the_initial_state(kind):
    model = small_model(kind, dtype=torch.float32).train()
    states, actions, rtg, timesteps = (x.float() if x.is_floating_point() else x for x in episode(2, 4))
    _, state = model.forward_from(None, states, actions, rtg, timesteps)
    assert any(t.requires_grad for layer in state for t in layer)
    carried = model.carried_state(state, torch.tensor([True, False]))
    initial = model.backbone.initial_state(2, torch.float32, "cpu")
    for layer, old, fresh in zip(carried, state, initial):
        for t, o, f in zip(layer, old, fresh):
            assert not t.requires_grad
            assert torch.equal(t[0], f[0]) and torch.equal(t[1], o[1].detach())


def test_dt_has_no_state_to_carry():
    model = small_model("dt")
    with pytest.raises(ValueError, match="'dt' has no recurrent state"):
        model.forward_from(None, *episode(1, 4))


def test_weight_decay_skips_rwkv_time_and_mix_parameters_and_corl_decays_everything():
    model = make_model("drwkv6", STATE_DIM, ACT_DIM, embed_dim=64, n_layers=2, head_size=32)
    names = {id(p): n for n, p in model.named_parameters()}
    decay, no_decay = weight_decay_groups(model, 1e-4)
    decayed = {names[id(p)].rsplit(".", 1)[-1] for p in decay["params"]}
    skipped = {names[id(p)] for p in no_decay["params"]}
    assert decay["weight_decay"] == 1e-4 and no_decay["weight_decay"] == 0.0
    assert not decayed & RWKV_NO_DECAY  # v5's (H,N) time_decay/time_first, the mixes, v6's LoRA factors
    assert {"backbone.blocks.0.att.mix_w1", "backbone.blocks.0.att.decay_w2", "backbone.blocks.1.att.time_first",
            "backbone.blocks.0.ffn.mix", "embedding.timestep.weight"} <= skipped
    assert "backbone.blocks.0.att.rkvg.weight" not in skipped and "backbone.blocks.0.ffn.key.weight" not in skipped
    every, none = weight_decay_groups(model, 1e-4, scope="all")
    assert len(every["params"]) == len(list(model.parameters())) and not none["params"]
    with pytest.raises(ValueError, match="weight decay scope must be one of"):
        weight_decay_groups(model, 1e-4, scope="some")


def test_rwkv_lm_and_corl_initialisation_details():
    L, C = 4, 64
    v6 = make_model("drwkv6", STATE_DIM, ACT_DIM, embed_dim=C, n_layers=L, head_size=32)
    v5 = make_model("drwkv5", STATE_DIM, ACT_DIM, embed_dim=C, n_layers=L, head_size=32)
    ramp = torch.arange(C) / C
    for layer in range(L):
        ratio_1_to_almost0 = 1 - layer / L
        # v6 channel mix: RWKV-LM x060 ramps with ratio_1_to_almost0 cubed; v4/v5 with the ratio itself
        torch.testing.assert_close(v6.backbone.blocks[layer].ffn.mix[0, 0], ramp ** ratio_1_to_almost0**3)
        torch.testing.assert_close(v5.backbone.blocks[layer].ffn.mix[0, 0], ramp**ratio_1_to_almost0)
        # ln_x scale ((1 + layer) / L) ** 0.7
        for model in (v5, v6):
            weight = model.backbone.blocks[layer].att.ln_x.weight
            torch.testing.assert_close(weight, torch.full((C,), ((1 + layer) / L) ** 0.7))
    # DT's q/k/v map: Xavier-uniform like nn.MultiheadAttention's in_proj (bound sqrt(6 / (C + 3C))), bias 0
    dt = make_model("dt", STATE_DIM, ACT_DIM, embed_dim=C)
    qkv = dt.backbone.blocks[0].attn.qkv
    bound = math.sqrt(6 / (C + 3 * C))
    assert qkv.weight.abs().max() <= bound and qkv.weight.std() > 0.8 * bound / math.sqrt(3)
    assert torch.equal(qkv.bias, torch.zeros(3 * C))
    assert dt.backbone.blocks[0].attn.proj.weight.std() < 0.03  # the output projection keeps GPT's 0.02


def test_paper_channel_mix_and_residual_dropout_fields():
    for kind in RWKV_KINDS:
        model = make_model(kind, STATE_DIM, ACT_DIM, embed_dim=64, head_size=32, ffn_ratio=4.0, rwkv_dropout=0.0)
        assert model.backbone.blocks[0].ffn.key.out_features == 256
        assert model.backbone.blocks[0].drop.p == 0.0 and model.embedding.drop.p == 0.1
    default = make_model("drwkv5", STATE_DIM, ACT_DIM, embed_dim=64, head_size=32)
    assert default.backbone.blocks[0].ffn.key.out_features == 224 and default.backbone.blocks[0].drop.p == 0.1
    with pytest.raises(ValueError, match="rwkv_dropout must be in"):
        make_model("drwkv6", STATE_DIM, ACT_DIM, rwkv_dropout=1.5)
    with pytest.raises(ValueError, match="ffn_ratio must be > 0"):
        make_model("drwkv6", STATE_DIM, ACT_DIM, ffn_ratio=0.0)


def test_paper_and_corl_presets_and_bad_recipe_settings():
    from drwkv.training.config import TrainConfig, config_from_args

    paper = config_from_args(["--preset", "paper"])
    assert (paper.learning_rate, paper.rwkv_dropout, paper.ffn_ratio, paper.loss_normalization, paper.eval_mode) == (
        1e-4, 0.0, 4.0, "all-slots", "window")
    corl = config_from_args(["--preset", "corl"])  # CORL's configs/offline/dt/hopper/medium_v2.yaml
    assert (corl.kind, corl.dataset, corl.embed_dim, corl.n_layers, corl.n_heads, corl.context_len) == (
        "dt", "hopper-medium", 128, 3, 1, 20)
    assert (corl.batch_size, corl.learning_rate, corl.weight_decay, corl.weight_decay_scope, corl.grad_clip) == (
        4096, 8e-4, 1e-4, "all", 0.25)
    assert (corl.warmup_steps, corl.updates, corl.eval_every, corl.eval_episodes, corl.eval_seed, corl.seed) == (
        10_000, 100_000, 5_000, 100, 42, 10)
    assert corl.target_returns == (3600.0, 1800.0) and corl.reward_scale == 0.001
    with pytest.raises(ValueError, match="state_carry needs a recurrent model"):
        TrainConfig(kind="dt", state_carry=True)
    with pytest.raises(ValueError, match="eval_mode 'recurrent' needs a recurrent model"):
        TrainConfig(kind="dt", eval_mode="recurrent")
    with pytest.raises(ValueError, match="eval_mode must be one of"):
        TrainConfig(eval_mode="sideways")
    with pytest.raises(ValueError, match="loss_normalization must be one of"):
        TrainConfig(loss_normalization="median")
    assert TrainConfig(kind="dt", eval_mode="window").eval_mode == "window"


def test_episode_lanes_walk_whole_episodes_in_consecutive_segments():
    import numpy as np

    from drwkv.training.segments import EpisodeLanes, SegmentSampler, StateNormalizer
    from datagen import synthetic_dataset

    data = synthetic_dataset(episodes=5, length=30)
    sampler = SegmentSampler(data, context_len=8, reward_scale=1.0, normalizer=StateNormalizer.fit(data.observations))
    rng = np.random.default_rng(0)
    lanes = EpisodeLanes(sampler, batch_size=16, rng=rng)
    assert set(lanes.offsets.tolist()) <= {0, 8, 16, 24} and len(set(lanes.offsets.tolist())) > 1  # out of phase
    visits = np.zeros(5)
    for _ in range(400):
        episodes, offsets = lanes.episodes.copy(), lanes.offsets.copy()
        batch, ended = lanes.next(rng)
        assert torch.equal(batch.timesteps[:, 0], torch.from_numpy(offsets))  # each row continues its episode
        assert np.array_equal(ended, offsets + 8 >= 30)  # 30 steps: segments at 0, 8, 16, 24 (6 real steps)
        kept = ~ended
        assert np.array_equal(lanes.episodes[kept], episodes[kept]) and np.array_equal(
            lanes.offsets[kept], offsets[kept] + 8)
        assert (lanes.offsets[ended] == 0).all()
        np.add.at(visits, episodes, 1)
    assert visits.min() > 0.8 * visits.mean()  # every episode is trained on about equally often
    saved = lanes.state_dict()
    again = EpisodeLanes(sampler, batch_size=16, rng=np.random.default_rng(5))
    again.load_state_dict(saved)
    state = rng.bit_generator.state
    first = lanes.next(rng)
    rng.bit_generator.state = state
    second = again.next(rng)
    assert torch.equal(first[0].states, second[0].states) and np.array_equal(first[1], second[1])
    with pytest.raises(ValueError, match="do not fit this sampler"):
        EpisodeLanes(sampler, batch_size=4, rng=rng).load_state_dict(saved)


# --- wired into the trainer, drwkv.train and drwkv.lifelong -------------------------------------------
def test_loss_normalization_real_steps_or_corl_all_slots():
    from drwkv.training.trainer import masked_action_loss

    pred, target = torch.zeros(1, 4, 2), torch.ones(1, 4, 2)
    target[0, 3] = 100.0  # padded
    mask = torch.tensor([[True, True, True, False]])
    assert masked_action_loss(pred, target, mask).item() == pytest.approx(1.0)
    assert masked_action_loss(pred, target, mask, "all-slots").item() == pytest.approx(0.75)  # 3 of 4 slots


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory):
    from drwkv.datasets import write_d4rl
    from datagen import synthetic_dataset

    path = tmp_path_factory.mktemp("data") / "synthetic.hdf5"
    write_d4rl(synthetic_dataset(length=30), path)
    return path


def carry_args(dataset, out, **extra):
    from tests.test_train import tiny_args

    settings = dict(kind="drwkv6", batch_size=4, context_len=8, updates=12, state_carry=True)
    return tiny_args(dataset, out, **{**settings, **extra})


def test_state_carry_run_resumes_bit_exactly_and_refuses_another_setting(dataset_file, tmp_path):
    import json

    from drwkv.train import main as train_main
    from drwkv.train import run
    from drwkv.training.config import config_from_args

    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    assert train_main(carry_args(dataset_file, straight, eval_mode="window")) == 0
    assert train_main(carry_args(dataset_file, resumed, updates=6, eval_mode="window")) == 0
    config = json.loads((resumed / "config.json").read_text())
    config["updates"] = 12
    (resumed / "config.json").write_text(json.dumps(config))
    assert train_main(carry_args(dataset_file, resumed, eval_mode="window")) == 0
    a = torch.load(straight / "checkpoint.pt", weights_only=False)
    b = torch.load(resumed / "checkpoint.pt", weights_only=False)
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert a["state_carry"]["lanes"] == b["state_carry"]["lanes"]
    summary = json.loads((straight / "summary.json").read_text())
    assert summary["eval_mode"] == "window" and summary["policy_ms_per_step"] > 0
    # the carried training differs from random segments on the same seed
    plain = tmp_path / "plain"
    assert train_main(carry_args(dataset_file, plain, state_carry=False, eval_mode="window")) == 0
    c = torch.load(plain / "checkpoint.pt", weights_only=False)
    assert c["state_carry"] is None and not all(torch.equal(a["model"][k], c["model"][k]) for k in a["model"])
    with pytest.raises(ValueError, match="other settings.*state_carry"):
        run(config_from_args(carry_args(dataset_file, straight, state_carry=False, eval_mode="window")))


def test_trainer_refuses_a_checkpoint_of_the_other_state_carry_setting(dataset_file, tmp_path):
    from drwkv.train import main as train_main
    from drwkv.train import prepare
    from drwkv.training.config import config_from_args
    from drwkv.training.trainer import CheckpointError

    out = tmp_path / "run"
    assert train_main(carry_args(dataset_file, out, updates=4)) == 0
    trainer = prepare(config_from_args(carry_args(dataset_file, tmp_path / "other", state_carry=False))).trainer
    with pytest.raises(CheckpointError, match="trained with state carry; it cannot resume without it"):
        trainer.load_checkpoint(out / "checkpoint.pt")


def test_dt_with_state_carry_or_recurrent_evaluation_is_refused_on_the_command_line(dataset_file, tmp_path, capsys):
    from drwkv.train import main as train_main

    assert train_main(carry_args(dataset_file, tmp_path / "a", kind="dt")) == 2
    assert "state_carry needs a recurrent model" in capsys.readouterr().err
    assert train_main(carry_args(dataset_file, tmp_path / "b", kind="dt", state_carry=False,
                                 eval_mode="recurrent")) == 2
    assert "eval_mode 'recurrent' needs a recurrent model" in capsys.readouterr().err


def test_lifelong_paper_preset_and_the_multitask_ceiling_keeps_one_optimiser(tmp_path):
    from drwkv.datasets import write_d4rl
    from drwkv.lifelong import PRESETS, LifelongConfig, LifelongRun
    from datagen import synthetic_dataset

    paper = LifelongConfig(**PRESETS["paper"])
    assert (paper.n_layers, paper.learning_rate, paper.warmup_steps, paper.updates_per_task) == (12, 1e-4, 1000, 10_000)
    assert (paper.replay_policy, paper.replay_capacity, paper.normalization, paper.reward_scale) == (
        "per-task-fifo", 10_000, "per-task", 1.0)
    assert round(paper.batch_size * paper.replay_fraction) == 32 and paper.batch_size - 32 == 64
    assert (paper.target_return, paper.eval_episodes, paper.dclaw_eval_noise, paper.eval_mode) == (12.0, 1, 0.0, "window")
    with pytest.raises(ValueError, match="state_carry is for single-task training"):
        LifelongConfig(state_carry=True)
    paths = []
    for t in range(2):
        paths.append(str(tmp_path / f"T{t}.hdf5"))
        write_d4rl(synthetic_dataset(episodes=3, seed=t, env_id=f"drwkv/DClawTurnFixed-T{t}-v1"), paths[-1])
    config = LifelongConfig(tasks=(0, 1), datasets=tuple(paths), kind="drwkv6", embed_dim=16, n_layers=1,
                            head_size=8, updates_per_task=4, batch_size=4, warmup_steps=6, eval_episodes=1,
                            strategy="multitask", eval_mode="window", target_return=12.0,
                            out=str(tmp_path / "mt"), progress=False)
    run = LifelongRun(config)
    results = run.run()
    assert run.trainer.scheduler.last_epoch == 8  # one warmup schedule over both stages, not two
    assert results["target_returns"] == [12.0, 12.0] and len(results["mean_return_all_tasks"]) == 2

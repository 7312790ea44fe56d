"""The fused recurrent step (one C++ op per action) equals the Python step: every kind (v4-v7), float64 to
1e-10 and float32 to 1e-5, over episodes longer than the training context, odd head sizes, several layer
counts (v7's value residual needs a second layer), batches, both initialisations; bitwise the same on any
thread count; re-packed when the parameters change; bad input refused before the state is touched, and
named."""
from __future__ import annotations

import copy

import pytest
import torch

from drwkv.models import make_model
from drwkv.ops.rwkv_step import FusedStep, packing_order

STATE_DIM, ACT_DIM = 5, 3
RWKV_KINDS = ["drwkv4", "drwkv5", "drwkv6", "drwkv7"]
TOLERANCE = {torch.float64: 1e-10, torch.float32: 1e-5}
# (embed_dim, head_size, n_layers): the small default, odd head sizes, one and three layers.
SHAPES = [(32, 16, 2), (40, 5, 3), (21, 7, 1), (24, 3, 2)]


pytestmark = pytest.mark.usefixtures("one_thread")


def model_of(kind, embed_dim=32, head_size=16, n_layers=2, dtype=torch.float64, seed=0, **overrides):
    torch.manual_seed(seed)
    config = dict(embed_dim=embed_dim, head_size=head_size, n_layers=n_layers, mix_lora_rank=4, decay_lora_rank=6,
                  context_len=4, max_ep_len=16, dropout=0.1)
    model = make_model(kind, STATE_DIM, ACT_DIM, **{**config, **overrides}).to(dtype).eval()
    with torch.no_grad():  # away from the initial values, so every path (v6's zero LoRA factors) matters
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return model


def episode(batch, steps, dtype, seed=1):
    g = torch.Generator().manual_seed(seed)
    states = torch.randn(batch, steps, STATE_DIM, generator=g, dtype=dtype)
    actions = torch.rand(batch, steps, ACT_DIM, generator=g, dtype=dtype) * 2 - 1
    rtg = torch.randn(batch, steps, generator=g, dtype=dtype)
    timesteps = torch.arange(steps).repeat(batch, 1) + torch.arange(batch).unsqueeze(1) * 3
    return states, actions, rtg, timesteps


def run(model, inputs, fused, state=None):
    """Steps through an episode; returns the actions (B, steps, A) and the final state."""
    states, actions, rtg, timesteps = inputs
    state = model.initial_state(states.shape[0]) if state is None else state
    out = []
    for t in range(states.shape[1]):
        a, state = model.step(state, rtg[:, t], states[:, t], timesteps[:, t], fused=fused)
        out.append(a)
        state = model.push_action(state, actions[:, t])
    return torch.stack(out, dim=1), state


def flat(state):
    return [t for layer in state.backbone for t in layer]


# ----------------------------------------------------------------------------------------------------
# Exactness
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: "C{}-N{}-L{}".format(*s))
@pytest.mark.parametrize("kind", RWKV_KINDS)
def test_fused_step_equals_the_python_step_over_an_episode(kind, shape, dtype):
    embed_dim, head_size, n_layers = shape
    model = model_of(kind, embed_dim, head_size, n_layers, dtype)
    # 19 steps: longer than the training context (4) and the timestep table (16), so clamped rows too.
    inputs = episode(batch=3, steps=19, dtype=dtype)
    fused, fused_state = run(model, inputs, fused=True)
    python, python_state = run(model, inputs, fused=False)
    tol = TOLERANCE[dtype]
    torch.testing.assert_close(fused, python, rtol=0, atol=tol)
    for a, b in zip(flat(fused_state), flat(python_state)):
        torch.testing.assert_close(a, b, rtol=tol, atol=tol)


@pytest.mark.parametrize("kind", RWKV_KINDS)
def test_fused_step_is_the_default_in_eval_and_batch_one_matches(kind):
    model = model_of(kind)
    inputs = episode(batch=1, steps=9, dtype=torch.float64)
    default, _ = run(model, inputs, fused=None)
    assert torch.equal(default, run(model, inputs, fused=True)[0])
    torch.testing.assert_close(default, run(model, inputs, fused=False)[0], rtol=0, atol=1e-10)


@pytest.mark.parametrize("kind", RWKV_KINDS)
def test_fused_and_python_steps_can_alternate_within_an_episode(kind):
    model = model_of(kind)
    states, actions, rtg, timesteps = inputs = episode(batch=2, steps=8, dtype=torch.float64)
    state, mixed = model.initial_state(2), []
    for t in range(8):
        a, state = model.step(state, rtg[:, t], states[:, t], timesteps[:, t], fused=t % 2 == 0)
        mixed.append(a)
        state = model.push_action(state, actions[:, t])
    torch.testing.assert_close(torch.stack(mixed, 1), run(model, inputs, fused=False)[0], rtol=0, atol=1e-10)


@pytest.mark.parametrize("kind", RWKV_KINDS)
def test_fused_step_does_not_depend_on_the_thread_count(kind):
    # Batch 48 at embedding 128: large enough that the matmuls and the WKV pairs split over threads.
    model = model_of(kind, embed_dim=128, head_size=32, n_layers=1, dtype=torch.float32)
    inputs = episode(batch=48, steps=3, dtype=torch.float32)
    torch.set_num_threads(1)
    one, one_state = run(model, inputs, fused=True)
    torch.set_num_threads(2)
    two, two_state = run(model, inputs, fused=True)
    assert torch.equal(one, two)
    assert all(torch.equal(a, b) for a, b in zip(flat(one_state), flat(two_state)))


@pytest.mark.parametrize("kind", RWKV_KINDS)
def test_published_initialisation_and_max_action_are_followed(kind):
    model = model_of(kind, n_layers=4, init="published", max_action=2.5)  # layer index act_dim = 3 < 4
    inputs = episode(batch=2, steps=6, dtype=torch.float64)
    fused = run(model, inputs, True)[0]
    assert fused.abs().max() > 1.0  # the head's scale is applied
    torch.testing.assert_close(fused, run(model, inputs, False)[0], rtol=0, atol=1e-10)


@pytest.mark.parametrize("kind", RWKV_KINDS)
def test_channel_mix_width_is_read_from_the_weights(kind):
    model = model_of(kind, ffn_dim=4 * 32 + 3)  # neither 3.5C nor a whole number of vectors
    inputs = episode(batch=2, steps=6, dtype=torch.float64)
    torch.testing.assert_close(run(model, inputs, True)[0], run(model, inputs, False)[0], rtol=0, atol=1e-10)


# ----------------------------------------------------------------------------------------------------
# Re-packing
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["drwkv6", "drwkv7"])
def test_parameters_changed_in_place_are_packed_again(kind):
    model = model_of(kind)
    inputs = episode(batch=2, steps=5, dtype=torch.float64)
    before, _ = run(model, inputs, fused=True)
    with torch.no_grad():
        model.backbone.blocks[1].ffn.value.weight.mul_(1.5)  # one parameter, deep in the last block
    after, _ = run(model, inputs, fused=True)
    assert (after - before).abs().max() > 1e-6
    torch.testing.assert_close(after, run(model, inputs, fused=False)[0], rtol=0, atol=1e-10)


def test_load_state_dict_data_replacement_and_dtype_changes_are_packed_again():
    model, other = model_of("drwkv5"), model_of("drwkv5", seed=3)
    inputs = episode(batch=1, steps=4, dtype=torch.float64)
    run(model, inputs, fused=True)
    model.load_state_dict(other.state_dict())
    torch.testing.assert_close(run(model, inputs, True)[0], run(other, inputs, False)[0], rtol=0, atol=1e-10)
    model.embedding.state_proj.weight.data = other.embedding.state_proj.weight.data * 2  # new storage
    torch.testing.assert_close(run(model, inputs, True)[0], run(model, inputs, False)[0], rtol=0, atol=1e-10)
    model.float()
    inputs32 = episode(batch=1, steps=4, dtype=torch.float32)
    torch.testing.assert_close(run(model, inputs32, True)[0], run(model, inputs32, False)[0], rtol=0, atol=1e-5)


def test_a_copied_model_steps_with_its_own_weights():
    model = model_of("drwkv4")
    inputs = episode(batch=1, steps=4, dtype=torch.float64)
    run(model, inputs, fused=True)
    twin = copy.deepcopy(model)
    with torch.no_grad():
        twin.head.proj.bias.add_(0.5)
    torch.testing.assert_close(run(twin, inputs, True)[0], run(twin, inputs, False)[0], rtol=0, atol=1e-10)
    torch.testing.assert_close(run(model, inputs, True)[0], run(model, inputs, False)[0], rtol=0, atol=1e-10)


# ----------------------------------------------------------------------------------------------------
# When it applies, and bad input
# ----------------------------------------------------------------------------------------------------
def test_fused_step_is_refused_where_it_does_not_apply():
    inputs = episode(batch=1, steps=1, dtype=torch.float64)
    states, _, rtg, timesteps = inputs
    for model, reason in ((model_of("dt", n_heads=2), "Decision-RWKV kinds"),
                          (model_of("drwkv5").train(), "dropout is active"),
                          (model_of("drwkv5", wkv_impl="reference"), "reference loops")):
        with pytest.raises(ValueError, match=reason):
            model.step(model.initial_state(1), rtg[:, 0], states[:, 0], timesteps[:, 0], fused=True)
        model.step(model.initial_state(1), rtg[:, 0], states[:, 0], timesteps[:, 0])  # the Python path


@pytest.mark.parametrize("kind", ["drwkv6", "drwkv7"])
@pytest.mark.parametrize("fused", [True, False])
def test_non_finite_inputs_and_negative_timesteps_raise_before_the_state_changes(fused, kind):
    model = model_of(kind)
    states, actions, rtg, timesteps = episode(batch=2, steps=3, dtype=torch.float64)
    _, state = run(model, (states[:, :2], actions[:, :2], rtg[:, :2], timesteps[:, :2]), fused)
    saved = [t.clone() for t in flat(state)]
    bad_obs = states[:, 2].clone()
    bad_obs[1, 0] = float("nan")
    with pytest.raises(ValueError, match="states contain NaN or inf"):
        model.step(state, rtg[:, 2], bad_obs, timesteps[:, 2], fused=fused)
    with pytest.raises(ValueError, match="returns_to_go contain NaN or inf"):
        model.step(state, torch.full_like(rtg[:, 2], float("inf")), states[:, 2], timesteps[:, 2], fused=fused)
    with pytest.raises(ValueError, match="timesteps must be >= 0"):
        model.step(state, rtg[:, 2], states[:, 2], -timesteps[:, 2] - 1, fused=fused)
    assert all(torch.equal(a, b) for a, b in zip(flat(state), saved))
    a, _ = model.step(state, rtg[:, 2], states[:, 2], timesteps[:, 2], fused=fused)  # and it goes on
    assert torch.isfinite(a).all()


def test_a_state_from_another_model_raises():
    model, other = model_of("drwkv5"), model_of("drwkv5")
    states, _, rtg, timesteps = episode(batch=1, steps=1, dtype=torch.float64)
    for fused in (True, False):
        with pytest.raises(ValueError, match="made by another model"):
            model.step(other.initial_state(1), rtg[:, 0], states[:, 0], timesteps[:, 0], fused=fused)
    _, state = model.step(model.initial_state(1), rtg[:, 0], states[:, 0], timesteps[:, 0])
    with pytest.raises(ValueError, match="made by another model"):
        other.push_action(state, torch.zeros(1, ACT_DIM, dtype=torch.float64))


@pytest.mark.parametrize("kind", ["drwkv6", "drwkv7"])
def test_op_rejects_a_state_of_the_wrong_shape(kind):
    model = model_of(kind)
    states, _, rtg, timesteps = episode(batch=2, steps=1, dtype=torch.float64)
    state = model.initial_state(1)  # batch 1, fed a batch of 2
    with pytest.raises(ValueError, match="must be"):
        model.step(state, rtg[:, 0], states[:, 0], timesteps[:, 0], fused=True)


def test_packing_order_covers_every_parameter_once():
    for kind in RWKV_KINDS:
        model = model_of(kind)
        named = packing_order(model)
        assert sorted(n for n, _ in named) == sorted(n for n, _ in model.named_parameters())


@pytest.mark.parametrize("kind", ["drwkv5", "drwkv7"])
def test_op_passes_opcheck(kind):
    model = model_of(kind)
    states, actions, rtg, timesteps = episode(batch=2, steps=1, dtype=torch.float64)
    state = model.initial_state(2)
    model.step(state, rtg[:, 0], states[:, 0], timesteps[:, 0], fused=True)
    f = model._fused
    args = (f.params, f.packed, flat(state), rtg[:, 0], states[:, 0], timesteps[:, 0], actions[:, 0], timesteps[:, 0])
    torch.library.opcheck(torch.ops.drwkv.rwkv_step.default, args,
                          test_utils=("test_schema", "test_faketensor"))


@pytest.mark.parametrize("kind", ["drwkv6", "drwkv7"])
@pytest.mark.parametrize("corrupt", ["states", "returns_to_go", "timesteps", "actions", "dtype", "pairing"])
def test_fake_step_refuses_what_the_op_refuses(corrupt, kind):
    from torch._subclasses.fake_tensor import FakeTensorMode

    model = model_of(kind)
    states, actions, rtg, timesteps = episode(batch=2, steps=1, dtype=torch.float64)
    state = model.initial_state(2)
    model.step(state, rtg[:, 0], states[:, 0], timesteps[:, 0], fused=True)
    f = model._fused
    inputs = {"returns_to_go": rtg[:, 0], "states": states[:, 0], "timesteps": timesteps[:, 0],
              "actions": actions[:, 0], "action_timesteps": timesteps[:, 0]}
    bad = {"states": ("states", states[:, 0, :-1]), "returns_to_go": ("returns_to_go", rtg[:1, 0]),
           "timesteps": ("timesteps", timesteps[:1, 0]), "actions": ("actions", actions[:, 0, :-1]),
           "dtype": ("states", states[:, 0].float()), "pairing": ("action_timesteps", None)}[corrupt]
    inputs[bad[0]] = bad[1]
    order = ("returns_to_go", "states", "timesteps", "actions", "action_timesteps")
    step = torch.ops.drwkv.rwkv_step.default
    with pytest.raises((ValueError, TypeError, RuntimeError)):
        step(f.params, f.packed, flat(state), *(inputs[n] for n in order))
    mode = FakeTensorMode()
    fake = lambda t: None if t is None else mode.from_tensor(t)  # noqa: E731
    with mode, pytest.raises(RuntimeError, match=r"(step|push_action|rwkv_step): "):
        step([fake(p) for p in f.params], fake(f.packed), [fake(s) for s in flat(state)],
             *(fake(inputs[n]) for n in order))


@pytest.mark.parametrize("kind", RWKV_KINDS)
def test_pack_names_a_parameter_of_the_wrong_shape(kind):
    model = model_of(kind)
    f = FusedStep(model)
    names = [n for n, _ in packing_order(model)]
    bad = max(i for i, n in enumerate(names) if n.endswith("att.ln_x.weight" if kind != "drwkv4" else "att.time_first"))
    params = list(f.params)
    params[bad] = params[bad][:-1]
    short_name = names[bad].split(".", 3)[-1]  # the name within its block, e.g. att.ln_x.weight
    with pytest.raises(ValueError, match=rf"rwkv_pack: parameter {bad} \({short_name}\) must be"):
        torch.ops.drwkv.rwkv_pack(params, f.dims, f.scalars)
    with pytest.raises(ValueError, match="rwkv_pack: got .* parameters, expected"):
        torch.ops.drwkv.rwkv_pack(f.params + [f.params[-1]], f.dims, f.scalars)
    with pytest.raises(ValueError, match="version must be 4, 5, 6 or 7"):
        torch.ops.drwkv.rwkv_pack(f.params, [8, *f.dims[1:]], f.scalars)

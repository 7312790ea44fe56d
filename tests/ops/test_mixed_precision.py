"""bf16 mixed precision (drwkv.mixed_precision): the custom ops under CPU autocast, every model kind's
forward and backward in bf16 against float32, and a short bf16 training run against float32's.

Stated tolerances (bf16 keeps 8 mantissa bits, a relative rounding of 2^-9 = 0.2% per product):
- the ops under autocast compute in float32: equal to the float32 op on the same (bf16) values;
- a model's actions (tanh-bounded, in [-1, 1]): max abs difference <= 0.02 from float32;
- the whole gradient vector: relative error ||g_bf16 - g_fp32|| / ||g_fp32|| <= 0.03, and every parameter's
  gradient tensor within 0.1 relative error (measured: 0.4% and below 5%);
- a 60-update training run: bf16's mean loss over the last 20 updates within 10% of float32's, and both
  at least halve from the first updates.
"""
import pytest
import torch

from drwkv import ops
from drwkv.mixed_precision import autocast_context, bf16_hardware, check_precision, warn_if_bf16_slow
from drwkv.models import make_model
from drwkv.models.config import KINDS
from drwkv.ops.token_mix import token_mix
from drwkv.training.config import TrainConfig, config_from_args
from drwkv.training.segments import Batch
from drwkv.training.trainer import Trainer, masked_action_loss

BF16 = torch.bfloat16
RAW = torch.ops.drwkv


@pytest.fixture(autouse=True)
def one_thread(restore_num_threads):
    """Small shapes: one thread is fastest, and immune to a busy machine's descheduled OpenMP workers."""
    torch.set_num_threads(1)


def randn(*shape, seed=0, scale=0.5):
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed)) * scale


def wkv_inputs(name, B=2, T=6, H=2, N=4):
    """(activations, parameters, state): activations in bf16 as matmul outputs are under autocast, the
    decay and bonus parameters and the state in float32."""
    if name == "wkv4":
        acts = [randn(B, T, H * N, seed=i).to(BF16) for i in range(2)]
        params = [randn(H * N, seed=5) - 1.0, randn(H * N, seed=6)]
        state = ops.wkv4_initial_state(B, H * N)
        state[:, :2] = randn(B, 2, H * N, seed=7)
        state[:, 2] = randn(B, H * N, seed=8)
        return acts, params, state
    acts = [randn(B, T, H, N, seed=i).to(BF16) for i in range(3)]
    w = randn(B, T, H, N, seed=4).to(BF16) - 1.0 if name == "wkv6" else randn(H, N, seed=4) - 1.0
    return acts + ([w] if name == "wkv6" else []), ([] if name == "wkv6" else [w]) + [randn(H, N, seed=5)], \
        randn(B, H, N, N, seed=6)


def ordered(name, acts, params):
    """The op's argument order: wkv4 (k, v, w, u), wkv5 (r, k, v, w, u), wkv6 (r, k, v, w, u) with w per token."""
    return acts + params if name != "wkv6" else acts[:3] + [acts[3]] + params


# ----------------------------------------------------------------------------------------------------
# The ops under autocast: float32 inside, float32 out, gradients in each input's dtype
# ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["wkv4", "wkv5", "wkv6"])
def test_wkv_under_autocast_is_the_float32_op(name):
    acts, params, state = wkv_inputs(name)
    args = [t.requires_grad_() for t in ordered(name, acts, params) + [state]]
    fn = getattr(ops, name)
    with torch.autocast("cpu", dtype=BF16):
        y, s = fn(*args[:-1], state=args[-1])
    assert y.dtype == s.dtype == torch.float32  # the recurrence and its state ran in float32
    (y.square().sum() + s.sum()).backward()
    grads = [a.grad for a in args]
    for a, g in zip(args, grads):
        assert g is not None and g.dtype == a.dtype and g.shape == a.shape
    # The same numbers as the float32 op on the float32 values of the same inputs.
    leaves = [a.detach().float().requires_grad_() for a in args]
    y32, s32 = fn(*leaves[:-1], state=leaves[-1])
    (y32.square().sum() + s32.sum()).backward()
    torch.testing.assert_close(y, y32, rtol=0, atol=0)
    torch.testing.assert_close(s, s32, rtol=0, atol=0)
    for a, g, leaf in zip(args, grads, leaves):
        torch.testing.assert_close(g, leaf.grad.to(a.dtype), rtol=0, atol=0)


@pytest.mark.parametrize("name", ["wkv4", "wkv5", "wkv6"])
def test_wkv_under_autocast_zero_state_is_float32(name):
    acts, params, _ = wkv_inputs(name)
    with torch.autocast("cpu", dtype=BF16):
        _, s = getattr(ops, name)(*ordered(name, acts, params))
    assert s.dtype == torch.float32


def test_token_mix_under_autocast_takes_mixed_dtypes():
    B, T, C, n = 3, 5, 8, 4
    x = randn(B, T, C, seed=1).requires_grad_()  # a LayerNorm output stays float32 under autocast
    prev, mix = randn(B, C, seed=2).requires_grad_(), randn(n, C, seed=3).requires_grad_()
    lora = randn(n, B, T, C, seed=4).to(BF16).requires_grad_()  # tanh(matmul) output: bf16
    with torch.autocast("cpu", dtype=BF16):
        out = token_mix(x, prev, mix, lora)
    assert out.dtype == torch.float32
    out.square().sum().backward()
    expected = token_mix(x.detach(), prev.detach(), mix.detach(), lora.detach().float())
    torch.testing.assert_close(out, expected, rtol=0, atol=0)
    assert lora.grad.dtype == BF16 and mix.grad.dtype == torch.float32


def test_mismatched_dtypes_outside_autocast_still_rejected():
    acts, params, _ = wkv_inputs("wkv5")
    with pytest.raises(TypeError, match="wkv5: .* has dtype"):
        ops.wkv5(*ordered("wkv5", acts, params))


@pytest.mark.parametrize("name", ["wkv4", "wkv5", "wkv6"])
def test_opcheck_under_autocast(name):
    acts, params, state = wkv_inputs(name)
    args = tuple(t.requires_grad_() for t in ordered(name, acts, params) + [state])
    with torch.autocast("cpu", dtype=BF16):
        torch.library.opcheck(getattr(RAW, f"{name}_forward").default, args)


def test_token_mix_opcheck_under_autocast():
    B, T, C, n = 2, 4, 8, 3
    args = (randn(B, T, C, seed=1).requires_grad_(), randn(B, C, seed=2).requires_grad_(),
            randn(n, C, seed=3).requires_grad_(), randn(n, B, T, C, seed=4).to(BF16).requires_grad_())
    with torch.autocast("cpu", dtype=BF16):
        torch.library.opcheck(RAW.token_mix_forward.default, args)


# ----------------------------------------------------------------------------------------------------
# Every model kind: bf16 forward and backward against float32
# ----------------------------------------------------------------------------------------------------
def small_model(kind, seed=0):
    torch.manual_seed(seed)
    model = make_model(kind, 11, 3, embed_dim=64, n_layers=2, head_size=32, dropout=0.0, context_len=10,
                       max_ep_len=100)
    for name, p in model.named_parameters():  # v6's zero-initialised LoRA factors: give them gradients to carry
        if name.endswith("_w1"):
            torch.nn.init.normal_(p, std=0.1)
    return model


def batch(B=8, K=10, seed=1):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(B, K, 11, generator=g), torch.rand(B, K, 3, generator=g) * 2 - 1,
            torch.randn(B, K, generator=g), torch.randint(0, 90, (B, 1), generator=g) + torch.arange(K),
            torch.ones(B, K, dtype=torch.bool))


def loss_and_grads(model, data, precision):
    states, actions, rtg, timesteps, mask = data
    model.zero_grad(set_to_none=True)
    with autocast_context(precision):
        predicted = model(states, actions, rtg, timesteps, padding_mask=mask)
        loss = masked_action_loss(predicted, actions, mask)
    loss.backward()
    return predicted.detach().float(), {n: p.grad.clone() for n, p in model.named_parameters()}


@pytest.mark.parametrize("kind", KINDS)
def test_bf16_forward_and_backward_match_float32(kind):
    model, data = small_model(kind), batch()
    out32, grads32 = loss_and_grads(model, data, "fp32")
    out16, grads16 = loss_and_grads(model, data, "bf16")
    assert (out16 - out32).abs().max().item() <= 0.02
    for name, g in grads16.items():
        assert g.dtype == torch.float32, name  # parameters and their gradients stay float32
    flat32 = torch.cat([g.flatten() for g in grads32.values()])
    flat16 = torch.cat([g.flatten() for g in grads16.values()])
    assert ((flat16 - flat32).norm() / flat32.norm()).item() <= 0.03
    for name in grads32:
        scale = grads32[name].norm().item()
        if scale > 1e-6 * flat32.norm().item():  # tensors with (numerically) no gradient have no direction
            assert (grads16[name] - grads32[name]).norm().item() <= 0.1 * scale, name


def test_bf16_training_tracks_float32():
    """60 Trainer updates (AdamW, clipping, warmup) on four fixed batches, from the same initialisation."""
    curves = {}
    for precision in ("fp32", "bf16"):
        trainer = Trainer(small_model("drwkv6"), None, batch_size=8, learning_rate=1e-3, weight_decay=1e-4,
                          betas=(0.9, 0.999), warmup_steps=5, grad_clip=0.25, seed=0, precision=precision)
        curves[precision] = [trainer.update(Batch(*batch(seed=step % 4))) for step in range(60)]
    first = {p: sum(c[:5]) / 5 for p, c in curves.items()}
    last = {p: sum(c[-20:]) / 20 for p, c in curves.items()}
    assert last["fp32"] < 0.5 * first["fp32"] and last["bf16"] < 0.5 * first["bf16"]
    assert abs(last["bf16"] - last["fp32"]) <= 0.1 * last["fp32"]


# ----------------------------------------------------------------------------------------------------
# The precision setting
# ----------------------------------------------------------------------------------------------------
def test_precision_names():
    check_precision("fp32")
    check_precision("bf16")
    with pytest.raises(ValueError, match="precision must be one of"):
        check_precision("fp16")
    with pytest.raises(ValueError, match="precision must be one of"):
        autocast_context("half")


def test_precision_flag_of_train_and_lifelong():
    from drwkv.lifelong import PRESETS as LIFELONG_PRESETS, LifelongConfig

    assert TrainConfig().precision == "fp32"
    assert config_from_args(["--precision", "bf16"]).precision == "bf16"
    assert config_from_args(["--precision", "bf16"], "", LifelongConfig, LIFELONG_PRESETS).precision == "bf16"
    with pytest.raises(ValueError, match="precision must be one of"):
        TrainConfig(precision="fp16")
    with pytest.raises(ValueError, match="precision must be one of"):
        LifelongConfig(precision="float16")


def test_slow_bf16_warning_once(monkeypatch, recwarn):
    import drwkv.mixed_precision as mp

    monkeypatch.setattr(mp, "_warned", False)
    monkeypatch.setattr(mp, "bf16_hardware", lambda: None)
    with pytest.warns(RuntimeWarning, match="neither AMX nor AVX512-BF16"):
        warn_if_bf16_slow("bf16")
    warn_if_bf16_slow("bf16")  # once per process
    warn_if_bf16_slow("fp32")
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_this_cpu_is_detected():
    flags = open("/proc/cpuinfo").read().split()
    expected = "AMX" if "amx_tile" in flags else "AVX512-BF16" if "avx512_bf16" in flags else None
    assert bf16_hardware() == expected


def test_every_training_op_has_the_float32_autocast_rule():
    # A new op that misses the rule would run its recurrence or statistics in bf16 under autocast.
    # rwkv_pack / rwkv_step are inference-only and take float32/float64 weights (autocast casts nothing
    # for an op without a rule, and the fused step refuses other dtypes).
    names = sorted(n for n in torch._C._dispatch_get_all_op_names() if n.startswith("drwkv::"))
    training_ops = [n for n in names if n not in ("drwkv::rwkv_pack", "drwkv::rwkv_step")]
    assert "drwkv::group_norm_gate_forward" in training_ops and "drwkv::wkv6_backward" in training_ops
    missing = [n for n in training_ops if not torch._C._dispatch_has_kernel_for_dispatch_key(n, "AutocastCPU")]
    assert missing == []

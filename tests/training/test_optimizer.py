"""The trainer's AdamW: fused, the same parameter groups, and the same updates as torch's default loop."""
import torch

from drwkv.models import make_model
from drwkv.models.decision import weight_decay_groups
from drwkv.training.trainer import Trainer, make_optimizer


def test_fused_adamw_keeps_the_weight_decay_groups_and_the_updates():
    torch.manual_seed(0)
    model = make_model("drwkv6", 5, 3, embed_dim=32, n_layers=2, head_size=16)
    twin = make_model("drwkv6", 5, 3, embed_dim=32, n_layers=2, head_size=16)
    twin.load_state_dict(model.state_dict())
    fused = make_optimizer(model, 1e-3, 1e-2, (0.9, 0.999), "matrices")
    plain = torch.optim.AdamW(weight_decay_groups(twin, 1e-2, "matrices"), lr=1e-3, betas=(0.9, 0.999))
    assert fused.defaults["fused"] and not plain.defaults["fused"]
    ids = {id(p): n for n, p in model.named_parameters()}
    twin_ids = {id(p): n for n, p in twin.named_parameters()}
    for a, b in zip(fused.param_groups, plain.param_groups):
        assert [ids[id(p)] for p in a["params"]] == [twin_ids[id(p)] for p in b["params"]]
        assert a["weight_decay"] == b["weight_decay"]
    g = torch.Generator().manual_seed(1)
    for _ in range(5):
        for p, q in zip(model.parameters(), twin.parameters()):
            p.grad = torch.randn(p.shape, generator=g)
            q.grad = p.grad.clone()
        fused.step()
        plain.step()
    for p, q in zip(model.parameters(), twin.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-6, atol=1e-7)


def test_a_checkpoint_of_the_unfused_optimizer_resumes_fused(tmp_path):
    torch.manual_seed(0)
    model = make_model("dt", 5, 3, embed_dim=16, n_layers=1, n_heads=2)
    kwargs = dict(batch_size=4, learning_rate=1e-3, weight_decay=1e-4, betas=(0.9, 0.999), warmup_steps=0,
                  grad_clip=0.25, seed=0)
    old = Trainer(model, None, **kwargs)
    old.optimizer = torch.optim.AdamW(weight_decay_groups(model, 1e-4), lr=1e-3)  # as before the change
    old.scheduler = torch.optim.lr_scheduler.LambdaLR(old.optimizer, lambda step: 1.0)
    old.save_checkpoint(tmp_path / "checkpoint.pt")
    new = Trainer(make_model("dt", 5, 3, embed_dim=16, n_layers=1, n_heads=2), None, **kwargs)
    new.load_checkpoint(tmp_path / "checkpoint.pt")
    assert all(group["fused"] for group in new.optimizer.param_groups)


def test_the_fused_rwkv_step_sees_the_weights_of_every_update():
    # The fused AdamW does not bump the parameters' version counters by itself; the trainer does, so the
    # fused recurrent step (which re-packs its weights when their versions change) never acts on stale ones.
    from drwkv.training.segments import Batch

    torch.manual_seed(0)
    model = make_model("drwkv6", 5, 3, embed_dim=32, n_layers=1, head_size=16, context_len=4, max_ep_len=64)
    trainer = Trainer(model, None, batch_size=4, learning_rate=1e-2, weight_decay=1e-4, betas=(0.9, 0.999),
                      warmup_steps=0, grad_clip=1.0, seed=0)
    g = torch.Generator().manual_seed(1)
    batch = Batch(states=torch.randn(4, 4, 5, generator=g), actions=torch.rand(4, 4, 3, generator=g) * 2 - 1,
                  returns_to_go=torch.randn(4, 4, generator=g), timesteps=torch.arange(4).repeat(4, 1),
                  padding_mask=torch.ones(4, 4, dtype=torch.bool))
    obs, rtg, t = torch.randn(2, 5, generator=g), torch.ones(2), torch.zeros(2, dtype=torch.long)

    def act(fused):
        model.eval()
        actions, _ = model.step(model.initial_state(2), rtg, obs, t, fused=fused)
        return actions

    previous = act(fused=True)  # packs the weights before any update (the repro's case)
    for _ in range(3):
        trainer.update(batch)
        now = act(fused=True)
        torch.testing.assert_close(now, act(fused=False), rtol=1e-5, atol=1e-6)
        assert not torch.allclose(now, previous), "the fused step did not see the update"
        previous = now

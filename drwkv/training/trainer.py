"""The one trainer for every decision model kind: updates, checkpoints and the training loop.

A ``Trainer`` owns a model, its AdamW optimiser with linear warmup, a segment sampler and the random
generators. ``update`` does one gradient step on a batch; ``train`` runs a loop of updates with
progress, logging, periodic evaluation and checkpoints. Lifelong learning reuses ``update`` and the
checkpointing with its own data mixing.

Reproducibility: the model is initialised from ``seed``, batches come from a numpy generator seeded
with ``seed``, dropout from torch's generator; all three generators are saved in every checkpoint,
so a run interrupted and resumed gives the same weights as one that was not. With ``state_carry``
(truncated BPTT, DRWKV only) the episode lanes and the carried states are saved too.
"""
from __future__ import annotations

import json
import pickle
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from tqdm import tqdm

from drwkv.mixed_precision import autocast_context, warn_if_bf16_slow
from drwkv.models.decision import weight_decay_groups
from drwkv.training.allocator import keep_freed_memory
from drwkv.training.interrupts import Interrupted, pending, stop_on_signals
from drwkv.training.segments import Batch, EpisodeLanes, SegmentSampler

CHECKPOINT_NAME = "checkpoint.pt"


def masked_action_loss(predicted: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
                       normalization: str = "real-steps") -> torch.Tensor:
    """Squared error of the real (unpadded) steps, averaged over the real steps (``real-steps``) or over
    every slot of the batch, padding included as zeros (``all-slots``: CORL's ``(loss * mask).mean()``,
    which shrinks the gradient of batches with much padding)."""
    weights = mask.to(predicted.dtype).unsqueeze(-1)
    squared = (predicted - target).square() * weights
    if normalization == "all-slots":
        return squared.mean()
    return squared.sum() / (weights.sum() * predicted.shape[-1]).clamp(min=1)


def make_optimizer(model: torch.nn.Module, learning_rate: float, weight_decay: float,
                   betas: tuple[float, float], scope: str = "matrices") -> torch.optim.AdamW:
    """AdamW with weight decay on the parameters ``scope`` names (see ``weight_decay_groups``).

    The fused implementation (one kernel per parameter for the whole update) where every parameter is on
    the CPU or CUDA: the same AdamW, 3-4x cheaper than the default per-tensor loop on the CPU; the
    results agree to rounding (about 1e-8 after a few steps), not bit for bit."""
    groups = weight_decay_groups(model, weight_decay, scope)
    return torch.optim.AdamW(groups, lr=learning_rate, betas=betas, fused=_fusable(model))


def _fusable(model: torch.nn.Module) -> bool:
    return all(p.device.type in ("cpu", "cuda") and p.is_floating_point() for p in model.parameters())


def warmup_schedule(optimizer: torch.optim.Optimizer, warmup_steps: int) -> torch.optim.lr_scheduler.LambdaLR:
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: min(1.0, (step + 1) / warmup_steps) if warmup_steps else 1.0
    )


class CheckpointError(ValueError):
    """A checkpoint file that cannot be read or does not belong to this run."""


@dataclass
class TrainerState:
    step: int = 0
    elapsed_s: float = 0.0  # training wall time summed over every session of the run


class Trainer:
    def __init__(self, model: torch.nn.Module, sampler: SegmentSampler, *, batch_size: int,
                 learning_rate: float, weight_decay: float, betas: tuple[float, float], warmup_steps: int,
                 grad_clip: float, seed: int, precision: str = "fp32", loss_normalization: str = "real-steps",
                 weight_decay_scope: str = "matrices", state_carry: bool = False):
        keep_freed_memory()  # updates reuse their activations' memory instead of page-faulting it anew
        self.model = model
        self.sampler = sampler
        self.batch_size = batch_size
        self.grad_clip = grad_clip
        warn_if_bf16_slow(precision)  # at start-up, once per process
        self.precision = precision  # "bf16": the forward and loss run under CPU autocast
        self.loss_normalization = loss_normalization
        self.weight_decay_scope = weight_decay_scope
        self.optimizer = make_optimizer(model, learning_rate, weight_decay, betas, weight_decay_scope)
        self.scheduler = warmup_schedule(self.optimizer, warmup_steps)
        self.rng = np.random.default_rng(seed)
        self.state = TrainerState()
        # Truncated BPTT: each batch row walks an episode; ``carry`` is the rows' detached state after their
        # last segment (None: the zero state).
        self.lanes = EpisodeLanes(sampler, batch_size, self.rng) if state_carry else None
        self.carry: list | None = None
        # An extra loss term (EWC's penalty in lifelong learning), added to every update's loss.
        self.regularizer: Callable[[], torch.Tensor] | None = None

    # --- one update ----------------------------------------------------------------------------------
    def loss(self, batch: Batch) -> torch.Tensor:
        with autocast_context(self.precision):  # the backward runs outside it, as torch.autocast asks
            predicted = self.model(batch.states, batch.actions, batch.returns_to_go, batch.timesteps,
                                   padding_mask=batch.padding_mask)
            return masked_action_loss(predicted, batch.actions, batch.padding_mask, self.loss_normalization)

    def _carried_loss(self) -> torch.Tensor:
        """The loss of the lanes' next segments, each row started from its carried state; keeps the rows'
        new states (detached; zero for rows whose episode just ended) for the next update."""
        batch, ended = self.lanes.next(self.rng)
        with autocast_context(self.precision):
            predicted, state = self.model.forward_from(self.carry, batch.states, batch.actions,
                                                       batch.returns_to_go, batch.timesteps,
                                                       padding_mask=batch.padding_mask)
            loss = masked_action_loss(predicted, batch.actions, batch.padding_mask, self.loss_normalization)
        self.carry = self.model.carried_state(state, torch.from_numpy(ended))
        return loss

    def update(self, batch: Batch | None = None) -> float:
        """One AdamW step on ``batch`` (drawn from the sampler, or the episode lanes with state carry, if
        not given); returns the loss."""
        self.model.train()
        if self.lanes is not None:
            if batch is not None:
                raise ValueError("a state-carry trainer draws its own batches from its episode lanes")
            loss = self._carried_loss()
        else:
            loss = self.loss(batch if batch is not None else self.sampler.sample(self.batch_size, self.rng))
        total = loss + self.regularizer() if self.regularizer is not None else loss
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.grad_clip)
        self.optimizer.step()
        if any(group.get("fused") for group in self.optimizer.param_groups):
            # The fused AdamW updates the parameters in place without bumping their version counters;
            # whatever checks them (the fused RWKV step re-packs its weights when they change) must see it.
            torch.autograd.graph.increment_version([p for g in self.optimizer.param_groups for p in g["params"]])
        self.scheduler.step()
        self.state.step += 1
        return float(loss.detach())

    # --- checkpoints ---------------------------------------------------------------------------------
    def save_checkpoint(self, path: Path, extra: dict | None = None) -> None:
        payload = {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            # Plain data only, so that loading needs no pickled Python objects (see load_checkpoint):
            # numpy's generator state (a dict of 128-bit ints) as JSON text, torch's as its byte tensor.
            "numpy_rng": json.dumps(self.rng.bit_generator.state),
            "torch_rng": torch.get_rng_state(),
            "step": self.state.step,
            "elapsed_s": self.state.elapsed_s,
            "state_carry": None if self.lanes is None else {"lanes": self.lanes.state_dict(), "carry": self.carry},
            "extra": extra or {},
        }
        path = Path(path)
        tmp = path.with_suffix(".tmp")
        torch.save(payload, tmp)
        tmp.replace(path)  # atomic: an interruption never leaves a half-written checkpoint

    def load_checkpoint(self, path: Path) -> dict:
        """Restores a checkpoint written by ``save_checkpoint``; returns its ``extra``.

        Loaded with ``weights_only=True``: tensors and plain data (dicts, lists, str, numbers) only. A run
        directory from someone else cannot run code when it is resumed; a checkpoint holding any other
        pickled object (a callable, a numpy array) is refused with a ``CheckpointError``.
        """
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as error:  # torch.load raises many types on a damaged file
            # A refused global (a class or callable to import) means pickled objects; any other unpickling
            # error (torch words both "Weights only load failed") is a damaged file.
            if isinstance(error, pickle.UnpicklingError) and "GLOBAL" in str(error):
                refused = next(line.strip().rstrip(".") for line in str(error).splitlines() if "GLOBAL" in line)
                raise CheckpointError(
                    f"checkpoint {path} holds pickled Python objects, not only tensors and plain data ({refused}); "
                    "it is not loaded, since unpickling them could run code. Delete it to start the run afresh"
                ) from None
            raise CheckpointError(
                f"checkpoint {path} is corrupt ({type(error).__name__}: {error}); delete it to start the run afresh"
            ) from error
        carried = payload.get("state_carry") if isinstance(payload, dict) else None
        if (carried is not None) != (self.lanes is not None):
            was, now = ("with", "without") if carried is not None else ("without", "with")
            raise CheckpointError(f"checkpoint {path} was trained {was} state carry; it cannot resume {now} it "
                                  "(use the run's own --state-carry setting, or another --out)")
        try:
            if carried is not None:
                self.lanes.load_state_dict(carried["lanes"])
                self.carry = carried["carry"]
            self.model.load_state_dict(payload["model"])
            self.optimizer.load_state_dict(payload["optimizer"])
            for group in self.optimizer.param_groups:  # a checkpoint from before the fused AdamW keeps this one
                group["fused"] = _fusable(self.model)
            self.scheduler.load_state_dict(payload["scheduler"])
            rng_state = payload["numpy_rng"]
            self.rng.bit_generator.state = json.loads(rng_state) if isinstance(rng_state, str) else rng_state
            torch.set_rng_state(payload["torch_rng"])
            self.state = TrainerState(step=int(payload["step"]), elapsed_s=float(payload["elapsed_s"]))
        except Exception as error:  # another model's, or not a trainer checkpoint at all
            raise CheckpointError(
                f"checkpoint {path} is corrupt or does not match this model ({type(error).__name__}: {error}); "
                "delete it to start the run afresh"
            ) from error
        return payload.get("extra", {})

    # --- the loop ------------------------------------------------------------------------------------
    def reset_optimizer(self, learning_rate: float, weight_decay: float, betas: tuple[float, float],
                        warmup_steps: int) -> None:
        """A fresh AdamW and warmup (lifelong learning starts each task this way, as the published code did)."""
        self.optimizer = make_optimizer(self.model, learning_rate, weight_decay, betas, self.weight_decay_scope)
        self.scheduler = warmup_schedule(self.optimizer, warmup_steps)

    def train(self, until_step: int, *, log_every: int = 25, on_log: Callable[[int, float, float], None] | None = None,
              every: int = 0, on_every: Callable[[int], None] | None = None, checkpoint_every: int = 0,
              on_checkpoint: Callable[[int], None] | None = None, progress: bool = True,
              description: str = "training", next_batch: Callable[[], Batch] | None = None,
              bar_start: int = 0) -> None:
        """Updates until ``self.state.step == until_step``, calling the hooks on their schedules.

        The progress bar counts the updates from ``bar_start`` (lifelong learning: the task's first update).

        Batches come from ``next_batch`` when given (lifelong learning mixes replay in), else the sampler.
        A SIGINT or SIGTERM ends the loop after the current update: ``on_checkpoint`` is called (if it was
        not just called) and ``Interrupted`` is raised.
        """
        bar = tqdm(total=until_step - bar_start, initial=self.state.step - bar_start, desc=description,
                   disable=not progress,
                   dynamic_ncols=True)
        losses: list[float] = []
        try:
            with stop_on_signals():
                while self.state.step < until_step:
                    start = time.perf_counter()
                    losses.append(self.update(next_batch() if next_batch else None))
                    self.state.elapsed_s += time.perf_counter() - start
                    step = self.state.step
                    bar.update(1)
                    if step % log_every == 0 or step == until_step:
                        mean_loss = float(np.mean(losses))
                        losses.clear()
                        bar.set_postfix(loss=f"{mean_loss:.4f}")
                        if on_log:
                            on_log(step, mean_loss, self.scheduler.get_last_lr()[0])
                    if on_every and every and step % every == 0 and step != until_step:
                        on_every(step)
                    checkpointed = bool(checkpoint_every and (step % checkpoint_every == 0 or step == until_step))
                    if on_checkpoint and checkpointed:
                        on_checkpoint(step)
                    if (signum := pending()) is not None:
                        if on_checkpoint and not checkpointed:
                            on_checkpoint(step)
                        raise Interrupted(signum, f"at update {step} of {until_step}")
        finally:
            bar.close()

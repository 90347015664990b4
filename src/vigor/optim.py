"""The project's Adam: torch's update rule (no weight decay) over parameters kept in ONE flat buffer, and
the early stopping that snapshots that buffer (:class:`EarlyStopping`).

Two uses share it:

* ensembles (:mod:`vigor.discriminator`): parameters whose leading dimension indexes ``E`` independent
  members (``num_members=E``). Every member has its own step count, and :meth:`Adam.step` can update only
  the members in an ``active`` mask, leaving the others' parameters, moments and step counts bit-for-bit
  unchanged (early stopping freezes members this way);
* one flat parameter vector with a hand-written gradient (:mod:`vigor.methods.bc_trajectory`): no member
  structure, one step count, and one fused kernel per step where torch has ``torch._fused_adam_``.

Keeping the parameters in one buffer makes a step a fixed handful of tensor operations whatever the number
of parameter tensors, which matters because both uses are dominated by per-step overhead. The synthetic
Planar Reacher expert's trajectory optimisation uses it too (``torch.optim`` imports ``torch._dynamo``,
over a second on first use).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import torch

ADAM_BETAS, ADAM_EPS = (0.9, 0.999), 1e-8  #: torch.optim.Adam's defaults


class Adam:
    """Adam (no weight decay) over parameters that live in one flat buffer :attr:`flat`.

    A single contiguous tensor already is its flat buffer and stays where it is. Several tensors are
    copied into a new buffer ``[P_total]`` (parameter after parameter, each a contiguous block) and each
    becomes a view of its block, so a module's own views and reshapes stay free; the module must then not
    be moved (``.to()``) afterwards. Gradients live in :attr:`flat_grad`: either the given ``grad`` tensor
    (for hand-written gradients) or a new buffer whose views become the parameters' ``.grad``, into which
    autograd accumulates in place.

    Without ``num_members`` all elements share one step count and each step is torch's fused Adam kernel
    where it exists. With ``num_members=E`` every parameter's leading dimension indexes members, each with
    its own step count, and :meth:`step` takes an ``active`` mask; with all members active each member
    follows ``torch.optim.Adam``'s update (same formula and order of operations).

    Args:
        params: one tensor or several, all on one device and of one dtype.
        lr: learning rate.
        betas, eps: Adam's constants (torch's defaults).
        num_members: ``E``, the leading dimension of every parameter, for per-member steps.
        grad: the gradient tensor of a single ``params`` tensor, filled by the caller before each step.
    """

    def __init__(
        self,
        params: torch.Tensor | Iterable[torch.Tensor],
        lr: float,
        betas: tuple[float, float] = ADAM_BETAS,
        eps: float = ADAM_EPS,
        num_members: int | None = None,
        grad: torch.Tensor | None = None,
    ) -> None:
        self.params = [params] if torch.is_tensor(params) else list(params)
        self.lr, self.betas, self.eps = lr, betas, eps
        self.num_members = num_members
        if not self.params:
            raise ValueError("Adam needs at least one parameter tensor")
        if num_members is not None and any(p.shape[:1] != (num_members,) for p in self.params):
            raise ValueError(f"all parameters need the leading member dimension {num_members}")
        if grad is not None and len(self.params) != 1:
            raise ValueError("a given gradient tensor needs a single parameter tensor")
        self.flat = self._flatten()
        if grad is not None:
            if grad.shape != self.params[0].shape or not grad.is_contiguous():
                raise ValueError("the gradient must be a contiguous tensor of the parameter's shape")
            self.flat_grad = grad.view(-1)
        else:
            self.flat_grad = torch.zeros_like(self.flat)
            offset = 0
            for p in self.params:  # autograd accumulates into these views in place
                p.grad = self.flat_grad[offset : offset + p.numel()].view_as(p)
                offset += p.numel()
        device = self.flat.device
        if num_members is None:
            self.member_of = None
            # a float tensor, as the fused kernel wants its step count
            self.steps = torch.zeros((), dtype=torch.float32, device=device)
        else:
            #: ``[P_total]`` the member owning each element of ``flat``
            self.member_of = torch.cat(
                [
                    torch.arange(num_members, device=device).repeat_interleave(p.numel() // num_members)
                    for p in self.params
                ]
            )
            self.steps = torch.zeros(num_members, dtype=torch.int64, device=device)
        self.exp_avg = torch.zeros_like(self.flat)
        self.exp_avg_sq = torch.zeros_like(self.flat)

    def _flatten(self) -> torch.Tensor:
        """The flat buffer: the single contiguous parameter itself, else a new one the parameters view."""
        first = self.params[0]
        if len(self.params) == 1 and first.is_contiguous():
            return first.detach().view(-1)
        if any(p.dtype != first.dtype or p.device != first.device for p in self.params):
            raise ValueError("all parameters need the same dtype and device")
        flat = torch.empty(sum(p.numel() for p in self.params), dtype=first.dtype, device=first.device)
        offset = 0
        with torch.no_grad():
            for p in self.params:
                n = p.numel()
                flat[offset : offset + n].copy_(p.reshape(-1))
                p.data = flat[offset : offset + n].view_as(p)
                offset += n
        return flat

    def expand(self, per_member: torch.Tensor) -> torch.Tensor:
        """``[E]`` -> ``[P_total]``: each member's value at every element of :attr:`flat` it owns."""
        if self.member_of is None:
            raise ValueError("expand needs an optimiser built with num_members")
        return per_member.index_select(0, self.member_of)

    def zero_grad(self) -> None:
        # zero in place (not ``None``) so that the gradients stay views of ``flat_grad``
        self.flat_grad.zero_()

    @torch.no_grad()
    def step(self, active: torch.Tensor | None = None) -> None:
        """One Adam step; with ``num_members``, only for the members where ``active`` (``[E]`` bool) is
        true (all members if ``None``)."""
        if self.member_of is None:
            if active is not None:
                raise ValueError("an active mask needs an optimiser built with num_members")
            self.steps.add_(1)
            if hasattr(torch, "_fused_adam_"):
                beta1, beta2 = self.betas
                torch._fused_adam_(
                    [self.flat], [self.flat_grad], [self.exp_avg], [self.exp_avg_sq], [], [self.steps],
                    lr=self.lr, beta1=beta1, beta2=beta2, weight_decay=0.0, eps=self.eps, amsgrad=False,
                    maximize=False,
                )  # fmt: skip
                return
        elif active is None:
            self.steps += 1
        else:
            self.steps += active.to(self.steps.dtype)
        self._update(None if active is None or bool(active.all()) else active)

    def _update(self, active: torch.Tensor | None) -> None:
        """The update after the step counts moved: all elements, or only the members in ``active``."""
        beta1, beta2 = self.betas
        # bias corrections in float64 (torch.optim.Adam computes them as Python floats); the clamp only
        # keeps never-stepped members finite, they are masked out below anyway
        step = self.steps.clamp(min=1).to(torch.float64)
        step_size = (self.lr / (1.0 - beta1**step)).to(self.flat.dtype)
        bias2_sqrt = (1.0 - beta2**step).sqrt().to(self.flat.dtype)
        if self.member_of is not None:
            step_size, bias2_sqrt = self.expand(step_size), self.expand(bias2_sqrt)
        m, v, g = self.exp_avg, self.exp_avg_sq, self.flat_grad
        new_m = m.lerp(g, 1.0 - beta1)
        new_v = v * beta2 + (1.0 - beta2) * g * g
        denom = (new_v.sqrt() / bias2_sqrt).add_(self.eps)
        new_flat = self.flat - step_size * (new_m / denom)
        if active is None:
            # the usual case: the same values, without three masked selects and the mask's expansion
            m.copy_(new_m)
            v.copy_(new_v)
            self.flat.copy_(new_flat)
            return
        mask = self.expand(active)
        m.copy_(torch.where(mask, new_m, m))
        v.copy_(torch.where(mask, new_v, v))
        self.flat.copy_(torch.where(mask, new_flat, self.flat))

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {
            "steps": self.steps.clone(),
            "exp_avg": self.exp_avg.clone(),
            "exp_avg_sq": self.exp_avg_sq.clone(),
        }

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict` (also the older flat-vector layout, whose step count is ``step``)."""
        self.steps.copy_(state["steps"] if "steps" in state else state["step"])
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])


# ------------------------------------------------------------------------------------- early stopping
def broadcast_members(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``[E]`` -> ``[E, 1, ..., 1]`` broadcastable against ``like`` (leading member dimension)."""
    return mask.view(-1, *([1] * (like.dim() - 1)))


class EarlyStopping:
    """Early stopping over the epochs of one fit, with best-weight snapshots of an :class:`Adam`'s buffer.

    Per member for an optimiser with ``num_members=E`` (the ensembles); else the one model is member 0 of
    ``E = 1``. All state tensors are ``[E]``, one value per member.

    The first ``warmup + 1`` epochs never count (``warmup=-1``: counting from the first epoch). Afterwards
    an improvement (strictly lower) of a member's loss snapshots the member (its parameters and buffers)
    and resets its patience; anything else, NaN included, costs one patience, and at 0 the member stops,
    gets its best snapshot back (the weights at construction if it never improved) and stays frozen for
    the rest of the fit. The epoch that triggers a stop is not part of the member's history: neither its
    epoch count :attr:`epochs` nor its recorded metrics include it. A member that runs out of epochs keeps
    its last weights unless the caller restores it (:meth:`restore`). The caller moves :attr:`epoch`.

    Args:
        optimizer: the fit's :class:`Adam`; its flat buffer ``[P_total]`` is what is snapshot.
        buffers: the network's buffers (batch-norm statistics, leading member dimension with
            ``num_members``), snapshot with the parameters.
        warmup, patience: the settings above.
        metrics: names of the per-member metrics to record for every counted epoch (see :attr:`last`).
        loss_dtype: of :attr:`best_loss`; float64 keeps a loss computed as a Python float exact.
    """

    #: the tensors in :meth:`state_dict` (besides ``epoch``, ``warmup``, ``last_<metric>``, ``best_buffers``)
    _SAVED_TENSORS = ("active", "has_best", "best_loss", "best_epoch", "patience", "epochs", "best_params")

    def __init__(
        self,
        optimizer: Adam,
        buffers: Sequence[torch.Tensor],
        warmup: int,
        patience: int,
        metrics: Iterable[str] = (),
        loss_dtype: torch.dtype = torch.float32,
    ) -> None:
        E, device = optimizer.num_members or 1, optimizer.flat.device

        def full(value: float, dtype: torch.dtype = torch.float32) -> torch.Tensor:
            return torch.full((E,), value, dtype=dtype, device=device)

        self.optimizer, self.buffers, self.max_patience = optimizer, list(buffers), patience
        self.epoch = 0  #: the next epoch to run
        self.warmup = warmup  #: epochs still to run before validation counts (negative: counting)
        self.active = full(True, torch.bool)  #: members still training
        self.has_best = full(False, torch.bool)  #: members with a best validation snapshot
        self.best_loss = full(math.inf, loss_dtype)
        self.best_epoch = full(-1, torch.int64)  #: the epoch of the best loss (-1: none yet)
        self.patience = full(patience, torch.int64)  #: epochs left without improvement
        self.epochs = full(0, torch.int64)  #: recorded epochs
        #: the metrics of each member's last recorded epoch (NaN before the first)
        self.last = {name: full(math.nan) for name in metrics}
        self.best_params = optimizer.flat.clone()  #: ``[P_total]``
        self.best_buffers = [b.clone() for b in self.buffers]

    @property
    def counting(self) -> bool:
        """Whether the validation loss of the coming epoch counts (the warmup is over)."""
        return self.warmup < 0

    def update(self, validation_loss: torch.Tensor | None, metrics: dict[str, torch.Tensor]) -> None:
        """End an epoch (without moving :attr:`epoch`): ``validation_loss`` ``[E]`` where it counts, ``None``
        for a warmup epoch or without a validation set; ``metrics`` the epoch's ``[E]`` values of every
        metric."""
        if validation_loss is None:
            self.warmup -= 1
            stop = torch.zeros_like(self.active)
        else:
            improved = self.active & (validation_loss < self.best_loss)
            self.best_loss = torch.where(improved, validation_loss, self.best_loss)
            self.best_epoch = torch.where(improved, self.epoch, self.best_epoch)
            self.has_best |= improved
            if bool(improved.any()):
                self._snapshot(improved)
            self.patience = torch.where(improved, self.max_patience, self.patience - self.active.long())
            stop = self.active & ~improved & (self.patience <= 0)
        recorded = self.active & ~stop
        self.epochs += recorded.long()
        self.last = {name: torch.where(recorded, metrics[name], value) for name, value in self.last.items()}
        if bool(stop.any()):
            self.restore(stop)
        self.active &= ~stop

    def _copy(self, members: torch.Tensor, dst: torch.Tensor, src: torch.Tensor, flat: bool) -> None:
        """``dst = src`` for the ``members`` (``[E]`` bool) only; ``flat``: the tensors are ``[P_total]``
        like the flat buffer, else a buffer (leading member dimension with ``num_members``)."""
        if self.optimizer.num_members is None:  # the one model: a plain copy, if at all
            if bool(members[0]):
                dst.copy_(src)
            return
        mask = self.optimizer.expand(members) if flat else broadcast_members(members, dst)
        dst.copy_(torch.where(mask, src, dst))

    def _snapshot(self, members: torch.Tensor) -> None:
        self._copy(members, self.best_params, self.optimizer.flat, True)
        for snapshot, b in zip(self.best_buffers, self.buffers, strict=True):
            self._copy(members, snapshot, b, False)

    def restore(self, members: torch.Tensor) -> None:
        """Give the ``members`` (``[E]`` bool) their best snapshot back."""
        self._copy(members, self.optimizer.flat, self.best_params, True)
        for snapshot, b in zip(self.best_buffers, self.buffers, strict=True):
            self._copy(members, b, snapshot, False)

    def state_dict(self) -> dict:
        """Copies on the CPU (the fit goes on changing its tensors in place). A member without a best
        snapshot (during the warmup, for one) stores a best loss of 0 for its ``inf``: a checkpoint holds
        finite floats only (:func:`vigor.runs.checkpoint_problem`), and ``has_best`` says which is which."""
        state = {name: getattr(self, name) for name in ("epoch", "warmup", *self._SAVED_TENSORS)}
        state.update({f"last_{name}": value for name, value in self.last.items()})
        state["best_loss"] = torch.where(self.has_best, self.best_loss, 0.0)
        state = {k: v.detach().cpu().clone() if torch.is_tensor(v) else v for k, v in state.items()}
        state["best_buffers"] = [b.detach().cpu().clone() for b in self.best_buffers]
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` (the optimiser and the networks are restored separately)."""
        self.epoch, self.warmup = state["epoch"], state["warmup"]
        for name in self._SAVED_TENSORS:
            getattr(self, name).copy_(state[name])
        self.best_loss.copy_(torch.where(self.has_best, self.best_loss, math.inf))
        for name, value in self.last.items():
            value.copy_(state[f"last_{name}"])
        for b, saved in zip(self.best_buffers, state["best_buffers"], strict=True):
            b.copy_(saved)

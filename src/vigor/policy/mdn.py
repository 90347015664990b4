"""A mixture density network from contexts to a mixture of ``K`` diagonal Gaussians over ProMP weights,
with hand-written gradients: the trajectory BC policies (BC(T), BC-GMM(T)).

The examples of trajectory BC fit in a few kilobytes, so every cost is per-step overhead. The parameters
live in one flat float32 tensor and the forward and backward passes are written out (about 40 small tensor
ops per step, no autograd graph; ``tests/test_bc_trajectory.py`` checks the gradient against autograd on
torch's ``MixtureSameFamily``), so one Adam kernel updates everything at once.
"""

from __future__ import annotations

import math

import torch

_LOG_2PI = math.log(2.0 * math.pi)


class MixtureDensityMLP:
    """Context -> mixture of ``K`` diagonal Gaussians over ``D`` weights, with hand-written gradients.

    Shapes: ``B`` examples, ``c`` context dimensions.

    Attributes:
        params: the flat float32 parameter vector; ``grad`` its gradient (filled by :meth:`loss_and_grad`).
    """

    def __init__(
        self,
        context_dim: int,
        dim: int,
        layers: int,
        width: int,
        num_components: int,
        train_weights: bool,
    ) -> None:
        self.dim, self.num_components = dim, num_components
        self.train_weights = train_weights and num_components > 1
        self.num_layers = layers
        self.head_outputs = num_components * dim + (num_components if self.train_weights else 0)
        self.shapes = shapes = self.layout(context_dim, dim, layers, width, num_components, train_weights)
        self.params = torch.zeros(sum(math.prod(s) for s in shapes))
        self.grad = torch.zeros_like(self.params)
        self._p = self._views(self.params)
        self._g = self._views(self.grad)
        self.initialize()

    @staticmethod
    def layout(
        context_dim: int, dim: int, layers: int, width: int, num_components: int, train_weights: bool
    ) -> list[tuple[int, ...]]:
        """The shapes of the parameters in the flat vector, in order (same arguments as the network): per
        hidden layer its weight and bias, then the head's, then the per-component log standard deviations."""
        shapes: list[tuple[int, ...]] = []
        fan_in = context_dim
        for _ in range(layers):
            shapes += [(width, fan_in), (width,)]
            fan_in = width
        heads = num_components * dim + (num_components if train_weights and num_components > 1 else 0)
        return [*shapes, (heads, fan_in), (heads,), (num_components, dim)]

    @classmethod
    def num_parameters(cls, *args: int | bool) -> int:
        """The length of :attr:`params` for the network's arguments, without building it."""
        return sum(math.prod(shape) for shape in cls.layout(*args))  # type: ignore[arg-type]

    def _views(self, flat: torch.Tensor) -> list[torch.Tensor]:
        views, offset = [], 0
        for shape in self.shapes:
            size = math.prod(shape)
            views.append(flat[offset : offset + size].view(shape))
            offset += size
        return views

    def initialize(self) -> None:
        """SB3's orthogonal initialisation from torch's global generator; biases and log-stds 0."""
        with torch.no_grad():
            self.params.zero_()
            for i in range(self.num_layers):
                torch.nn.init.orthogonal_(self._p[2 * i], gain=math.sqrt(2.0))
            head = self._p[2 * self.num_layers]
            K, D = self.num_components, self.dim
            for k in range(K):  # one linear head per component, as separately initialised modules
                torch.nn.init.orthogonal_(head[k * D : (k + 1) * D], gain=0.01)
            if self.train_weights:
                torch.nn.init.orthogonal_(head[K * D :], gain=0.01)

    @property
    def log_std(self) -> torch.Tensor:
        """``[K, D]``."""
        return self._p[-1]

    def _forward(self, x: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor | None]:
        """Hidden activations (input first), means ``[B, K, D]`` and logits ``[B, K]`` (None if uniform)."""
        hidden = [x]
        h = x
        p = self._p
        for i in range(self.num_layers):
            h = torch.tanh(torch.addmm(p[2 * i + 1], h, p[2 * i].t()))
            hidden.append(h)
        out = torch.addmm(p[2 * self.num_layers + 1], h, p[2 * self.num_layers].t())
        KD = self.num_components * self.dim
        means = out[:, :KD].view(-1, self.num_components, self.dim)
        logits = out[:, KD:] if self.train_weights else None
        return hidden, means, logits

    def distribution(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Means ``[B, K, D]``, standard deviations ``[K, D]``, mixture weights ``[B, K]`` at ``x [B, c]``."""
        with torch.no_grad():
            _, means, logits = self._forward(x)
            if logits is None:
                weights = torch.full((len(x), self.num_components), 1.0 / self.num_components)
            else:
                weights = torch.softmax(logits, -1)
            return means.clone(), torch.exp(self.log_std).clone(), weights

    def _terms(self, x: torch.Tensor, y: torch.Tensor):
        hidden, means, logits = self._forward(x)
        s = self.log_std
        inv_std = torch.exp(-s)
        z = (y[:, None, :] - means) * inv_std  # [B, K, D] whitened residuals
        zz = z * z
        component_entropy = s.sum(-1) + 0.5 * self.dim * (1.0 + _LOG_2PI)  # [K]
        # log N_k(y) = -zz/2 - sum(s) - D/2 log 2pi = -zz/2 - H_k + D/2
        component_log_prob = -0.5 * zz.sum(-1) - component_entropy + 0.5 * self.dim  # [B, K]
        if logits is None:
            log_weights = torch.full((1, self.num_components), -math.log(self.num_components))
        else:
            log_weights = torch.log_softmax(logits, -1)
        joint = component_log_prob + log_weights  # [B, K]
        return hidden, z, zz, inv_std, component_entropy, log_weights, joint

    def loss_terms(self, x: torch.Tensor, y: torch.Tensor, entropy_weight: float) -> dict[str, float]:
        """Mean NLL, mean (approximate) entropy and the loss ``nll - entropy_weight * entropy``."""
        with torch.no_grad():
            _, _, _, _, component_entropy, log_weights, joint = self._terms(x, y)
            nll = -float(torch.logsumexp(joint, -1).mean())
            weights = torch.exp(log_weights)
            entropy = float(((weights * (component_entropy - log_weights)).sum(-1)).mean())
        return {"loss": nll - entropy_weight * entropy, "nll": nll, "entropy": entropy}

    def loss_and_grad(self, x: torch.Tensor, y: torch.Tensor, entropy_weight: float) -> None:
        """Write the gradient of ``mean NLL - entropy_weight * mean entropy`` over the batch into ``grad``.

        With responsibilities ``r = softmax_k(log w_k + log N_k(y))`` and ``z = (y - mu) / sigma``:
        d(-log p)/d mu_k = -r_k z_k / sigma_k, d(-log p)/d s_k = -r_k (z_k^2 - 1) for the log-std ``s``,
        d(-log p)/d logits = w - r; the entropy ``sum_k w_k (H_k - log w_k)`` has dH/ds_k = w_k and
        dH/d logits_j = w_j (g_j - sum_k w_k g_k) with ``g = H - log w``.
        """
        B = x.shape[0]
        hidden, z, zz, inv_std, component_entropy, log_weights, joint = self._terms(x, y)
        g = self._g
        L = self.num_layers
        responsibility = torch.softmax(joint, -1)  # [B, K]
        d_clp = responsibility.mul_(-1.0 / B)  # d loss / d log N_k(y_b)
        grad_mean = (d_clp[..., None] * z) * inv_std  # [B, K, D]
        torch.sum(d_clp[..., None] * (zz - 1.0), 0, out=g[-1])
        if self.train_weights:
            weights = torch.exp(log_weights)
            gain = component_entropy - log_weights
            d_entropy = weights * (gain - (weights * gain).sum(-1, keepdim=True))
            d_logits = weights / B + d_clp - (entropy_weight / B) * d_entropy
            g[-1].sub_(weights.sum(0)[:, None], alpha=entropy_weight / B)
            d_out = torch.cat((grad_mean.view(B, -1), d_logits), 1)
        else:
            g[-1].sub_(entropy_weight / self.num_components)
            d_out = grad_mean.view(B, -1)
        torch.mm(d_out.t(), hidden[L], out=g[2 * L])
        torch.sum(d_out, 0, out=g[2 * L + 1])
        d_h = d_out @ self._p[2 * L]
        for i in range(L - 1, -1, -1):
            h = hidden[i + 1]
            d_pre = d_h * (1.0 - h * h)
            torch.mm(d_pre.t(), hidden[i], out=g[2 * i])
            torch.sum(d_pre, 0, out=g[2 * i + 1])
            if i > 0:
                d_h = d_pre @ self._p[2 * i]

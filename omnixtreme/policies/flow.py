"""Transformer flow-matching velocity-field policy (OmniXtreme's unified student).

Architecture (default sizes in `FlowConfig`):
  student obs (1504) = p (90) | c (64) | h (15 x 90)  -> running-stat normaliser (frozen outside training)
  17 tokens p, c, h_1..h_15, each by its OWN 2-layer MLP with 256 ReLU hidden units (in -> 256 -> d_model);
    the 16 tokens of dim 90 (p and the history steps) are one batched einsum over 16 weight sets, so per-token
    weights cost no Python loop. Per-token weights also tell the encoder which token is which: no positional
    embedding is needed.
  Transformer encoder (pre-LN, GELU, no dropout; depth 2, 4 heads, d_model 128, ff 512 by default)
    -> average over the 17 tokens -> Linear(d_model, 1024) = the 1024-D state embedding.
  velocity head: [embedding (1024) | Linear(29 -> 1024)(a_t) | sinusoidal(t) (1024)] = 3072
    -> MLP [2048, 2048, 2048] (SiLU) -> v (29).

Default size ≈ 16.2 M parameters: the head the issue fixes (3072 -> 2048 x 3 -> 29) alone is 14.7 M, so an
"about 15 M" model has a small encoder (1.4 M here); `param_count()` gives the exact number.

Flow matching (data at t = 0, noise at t = 1): a_t = (1 - t) a + t eps, eps ~ N(0, I); the field learns
v(a_t, t, o) = eps - a (the constant velocity d a_t / d t). Sampling integrates from t = 1 to 0 with 5 Euler
steps, a <- a - (1/5) v at t = 1, 0.8, 0.6, 0.4, 0.2 (`euler_times`).

t ~ Beta(alpha=1.5, beta=1.0) in training (density ∝ t^0.5, skewed to the noisy end, as in pi0 with our
t = 1 = noise convention). Inference only ever queries t in {1.0, ..., 0.2}; Beta(1.5, 1) puts 91 % of the
training mass on [0.2, 1] (uniform: 80 %) and most on t near 1, where the field must produce the whole action
from the observation alone. The action given o is close to unimodal (a deterministic expert's label), so the
near-data region t < 0.2 needs little capacity.

ONNX (issue 6): `encode(obs)` runs once per control step; `denoise(embedding, noise)` is the unrolled Euler
steps (the head's first layer folded: the embedding's part once per control step, the action's through a
29-column matrix, the time's as constants); `sample(obs, noise)` takes the initial noise as an input.
`velocity(embedding, a, t)` is the same field at any t (training).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
from torch import nn


# ---------------------------------------------------------------------------------------------- normaliser
class RunningNormalizer(nn.Module):
    """(x - mean) / (std + eps) with running mean / variance (Chan's parallel update); `update` only changes
    the stats when called, so they are frozen at export and in evaluation."""

    def __init__(self, dim: int, eps: float = 1e-2):
        super().__init__()
        self.eps = float(eps)
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).to(self.mean.dtype)
        n = x.shape[0]
        batch_mean, batch_var = x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        w = (n / total).to(self.mean.dtype)
        delta = batch_mean - self.mean
        self.mean.add_(w * delta)
        # first call: var = batch var (the initial var of 1 carries zero weight since count was 0)
        self.var.copy_((1 - w) * self.var + w * batch_var + w * (1 - w) * delta.square())
        self.count.copy_(total)

    @property
    def std(self) -> torch.Tensor:
        return self.var.clamp_min(0).sqrt()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / (self.std + self.eps)


# ------------------------------------------------------------------------------------------------- config
@dataclass
class FlowConfig:
    """Sizes and flow-matching settings of the velocity-field policy."""

    p_dim: int = 90
    """Proprioceptive frame p: q - q0, qd, base angular velocity, last action."""
    c_dim: int = 64
    """Command c: q_ref, qd_ref, 6-D torso orientation error."""
    history: int = 15
    """K past p frames in h (oldest first)."""
    action_dim: int = 29
    """Joints."""
    token_hidden: int = 256
    """Hidden (ReLU) width of every 2-layer token MLP."""
    d_model: int = 128
    """Transformer width."""
    depth: int = 2
    """Transformer encoder layers."""
    heads: int = 4
    """Attention heads."""
    ff_dim: int = 512
    """Feed-forward width of an encoder layer."""
    embed_dim: int = 1024
    """State embedding, noisy-action embedding and time embedding width (each)."""
    head_dims: list[int] = field(default_factory=lambda: [2048, 2048, 2048])
    """Hidden widths of the velocity MLP on the 3 x embed_dim concatenation."""
    time_alpha: float = 1.5
    """t ~ Beta(time_alpha, time_beta) in training (see the module docstring)."""
    time_beta: float = 1.0
    """Second Beta parameter."""
    steps: int = 5
    """Euler steps at inference."""
    normalizer_eps: float = 1e-2
    """eps of the observation normaliser's std."""

    @property
    def obs_dim(self) -> int:
        return self.p_dim + self.c_dim + self.history * self.p_dim

    @classmethod
    def tiny(cls, **kw) -> "FlowConfig":
        """CPU-test size (a few 10k parameters)."""
        base = dict(token_hidden=32, d_model=16, depth=1, heads=2, ff_dim=32, embed_dim=32, head_dims=[64, 64])
        return cls(**{**base, **kw})


def euler_times(steps: int) -> list[float]:
    """The t at which the sampler queries the field: 1, 1 - 1/steps, ..., 1/steps."""
    return [1.0 - k / steps for k in range(steps)]


def sinusoidal_embedding(t: torch.Tensor, dim: int, scale: float = 1000.0) -> torch.Tensor:
    """(N,) in [0, 1] -> (N, dim) [sin | cos] at geometric frequencies; t is scaled by 1000 so the fastest
    frequencies resolve the small steps between Euler times (transformer / diffusion convention)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = (scale * t.float()).unsqueeze(-1) * freqs
    emb = torch.cat([torch.sin(args), torch.cos(args)], dim=-1)
    return emb if dim % 2 == 0 else torch.cat([emb, torch.zeros_like(emb[:, :1])], dim=-1)


# ----------------------------------------------------------------------------------------------- modules
class TokenMLPs(nn.Module):
    """T independent 2-layer MLPs (in -> hidden -> ReLU -> out) on (N, T, in), one weight set per token."""

    def __init__(self, tokens: int, in_dim: int, hidden: int, out_dim: int):
        super().__init__()
        dims = [in_dim, hidden, out_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for a, b in zip(dims[:-1], dims[1:]):
            bound = 1.0 / math.sqrt(a)  # nn.Linear's default init, per token
            self.weights.append(nn.Parameter(torch.empty(tokens, a, b).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(tokens, b).uniform_(-bound, bound)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.einsum("nti,tio->nto", x, w) + b
            if i < len(self.weights) - 1:
                x = torch.relu(x)
        return x


def mlp(dims: list[int], activation: type[nn.Module] = nn.SiLU) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(dims) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


class FlowPolicy(nn.Module):
    """Velocity field v(a_t, t, o) with a once-per-step observation encoder; see the module docstring."""

    kind = "flow"

    def __init__(self, cfg: FlowConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or FlowConfig()
        self.normalizer = RunningNormalizer(cfg.obs_dim, cfg.normalizer_eps)
        # tokens of width p_dim: p (token 0) and the K history steps (tokens 1..K); c has its own MLP
        self.p_tokens = TokenMLPs(1 + cfg.history, cfg.p_dim, cfg.token_hidden, cfg.d_model)
        self.c_token = TokenMLPs(1, cfg.c_dim, cfg.token_hidden, cfg.d_model)
        layer = nn.TransformerEncoderLayer(cfg.d_model, cfg.heads, cfg.ff_dim, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, cfg.depth, norm=nn.LayerNorm(cfg.d_model),
                                             enable_nested_tensor=False)
        self.pool_proj = nn.Linear(cfg.d_model, cfg.embed_dim)
        self.action_proj = nn.Linear(cfg.action_dim, cfg.embed_dim)
        self.head = mlp([3 * cfg.embed_dim, *cfg.head_dims, cfg.action_dim])
        self._beta = None
        self._fold_cache = None  # (weights' identity and versions, folded first layer): see `_folded`

    # -- parts ------------------------------------------------------------------------------------------
    def tokens(self, obs: torch.Tensor) -> torch.Tensor:
        """Normalised student obs (N, 1504) -> 17 tokens (N, 17, d_model) in the order p, c, h_1..h_K."""
        c = self.cfg
        x = self.normalizer(obs)
        p, cmd = x[:, :c.p_dim], x[:, c.p_dim:c.p_dim + c.c_dim]
        h = x[:, c.p_dim + c.c_dim:].reshape(-1, c.history, c.p_dim)
        pt = self.p_tokens(torch.cat([p.unsqueeze(1), h], dim=1))  # (N, 1 + K, d)
        ct = self.c_token(cmd.unsqueeze(1))  # (N, 1, d)
        return torch.cat([pt[:, :1], ct, pt[:, 1:]], dim=1)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """Student obs (N, 1504) -> state embedding (N, embed_dim); once per control step."""
        return self.pool_proj(self.encoder(self.tokens(obs)).mean(dim=1))

    def velocity(self, embedding: torch.Tensor, a_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """v(a_t, t | embedding): (N, E), (N, 29), (N,) -> (N, 29)."""
        t_emb = sinusoidal_embedding(t, self.cfg.embed_dim)
        return self.head(torch.cat([embedding, self.action_proj(a_t), t_emb], dim=-1))

    # -- inference --------------------------------------------------------------------------------------
    def folded_first_layer(self, steps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The head's first Linear split by its input blocks for the fixed Euler times:
        W [emb | P a + p | sin(t)] + b = W_e emb + (W_a P) a + (W_a p + W_t sin(t_k) + b) =: W_e emb + M a + c_k.
        Returns (W_e (H, E), M (H, 29), c (steps, H)); per Euler step only M a (29 inputs instead of 3072) is
        left, and in an exported graph M and c are constants (folded at export)."""
        first, e = self.head[0], self.cfg.embed_dim
        w_e, w_a, w_t = first.weight[:, :e], first.weight[:, e:2 * e], first.weight[:, 2 * e:]
        times = torch.tensor(euler_times(steps), device=first.weight.device, dtype=first.weight.dtype)
        c = sinusoidal_embedding(times, e).to(w_t.dtype) @ w_t.T + (w_a @ self.action_proj.bias + first.bias)
        return w_e, w_a @ self.action_proj.weight, c

    def _folded(self, steps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """`folded_first_layer`, kept while the weights stay as they are (rollouts and eval call `sample` every
        control step with the same weights; the fold is a 2048 x 1024 x 29 product). Not kept under autograd."""
        if torch.is_grad_enabled():
            return self.folded_first_layer(steps)
        tensors = (self.head[0].weight, self.head[0].bias, self.action_proj.weight, self.action_proj.bias)
        key = (steps, *((t.data_ptr(), t._version, t.dtype, t.device) for t in tensors))
        if self._fold_cache is None or self._fold_cache[0] != key:
            self._fold_cache = (key, self.folded_first_layer(steps))
        return self._fold_cache[1]

    def denoise(self, embedding: torch.Tensor, noise: torch.Tensor, steps: int | None = None,
                folded: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """`steps` Euler steps a <- a - v / steps from a = noise at t = 1, 1 - 1/steps, ..., 1/steps, with the
        head's first layer folded (`folded_first_layer`, or `folded` precomputed by a frozen graph: the same
        field as `velocity`, ~40 % fewer weight reads per control step). A Python loop of constant length:
        unrolled when traced (ONNX)."""
        steps = int(steps or self.cfg.steps)
        w_e, m, c = self._folded(steps) if folded is None else folded
        base = nn.functional.linear(embedding, w_e)  # (N, H): the observation's part of every Euler step
        rest = self.head[1:]
        a = noise
        for k in range(steps):
            # F.linear (weight m, not m.T): onnxruntime's int8 quantizer names a transposed shared weight once per
            # use and rejects its own graph when the 5 Euler steps share one
            a = a - rest(nn.functional.linear(a, m) + (base + c[k])) / steps
        return a

    def sample(self, obs: torch.Tensor, noise: torch.Tensor | None = None, steps: int | None = None,
               generator: torch.Generator | None = None) -> torch.Tensor:
        """Actions (N, 29): a_1 = noise (~ N(0, I) if None), then the Euler steps of `denoise`."""
        emb = self.encode(obs)
        a = noise if noise is not None else torch.randn(obs.shape[0], self.cfg.action_dim, device=obs.device,
                                                        generator=generator)
        return self.denoise(emb, a, steps)

    def act(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """The action the policy executes (rollouts, eval): `sample` with fresh noise."""
        return self.sample(obs, generator=generator)

    # -- training ---------------------------------------------------------------------------------------
    def sample_times(self, n: int, device) -> torch.Tensor:
        if self._beta is None or self._beta[0] != str(device):
            dist = torch.distributions.Beta(torch.tensor(self.cfg.time_alpha, device=device),
                                            torch.tensor(self.cfg.time_beta, device=device))
            self._beta = (str(device), dist)
        return self._beta[1].sample((n,))

    def loss(self, obs: torch.Tensor, a_expert: torch.Tensor, t: torch.Tensor | None = None,
             noise: torch.Tensor | None = None) -> torch.Tensor:
        """Flow-matching loss mean ||v(a_t, t, o) - (eps - a)||^2 with a_t = (1 - t) a + t eps (mean over
        samples and action dims); t ~ Beta(alpha, beta), eps ~ N(0, I) unless given."""
        t = self.sample_times(obs.shape[0], obs.device) if t is None else t
        eps = torch.randn_like(a_expert) if noise is None else noise
        a_t = (1 - t).unsqueeze(-1) * a_expert + t.unsqueeze(-1) * eps
        v = self.velocity(self.encode(obs), a_t, t)
        return (v - (eps - a_expert)).square().mean()

    def param_count(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def config_dict(self) -> dict:
        return asdict(self.cfg)


__all__ = ["FlowConfig", "FlowPolicy", "RunningNormalizer", "TokenMLPs", "euler_times", "sinusoidal_embedding"]

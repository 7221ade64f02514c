"""Frozen, validated configuration of the LGTC network and its baselines (docs/semantics.md §5,
paper §III.B).

Every field has a docstring; derived sizes are properties. ``ModelConfig()`` is this project's
default network: the agent-relative encoder, ``G = F = 32``, final MLP ``[128, 128]`` (it learns
the default task faster per CPU-minute; docs/experiments/recipes.md). The paper's network is
``ModelConfig(encoder="paper", feat_dim=64, state_dim=64, encoder_hidden=64,
hidden=(256, 256))``, the model of ``lgtc.algos.presets.PAPER``.
"""

from __future__ import annotations

from dataclasses import dataclass

from lgtc.validation import is_int as _is_int
from lgtc.validation import is_number as _is_real
from lgtc.validation import requirer

VARIANTS = ("lgtc", "ippo")
ENCODERS = ("paper", "relative")
ACTIVATIONS = ("tanh", "relu", "elu", "silu")
LOG_STD_MODES = ("param", "state")
CONSUMER_POOLS = ("sum", "mean")
GATES = ("argmax", "soft")


_require = requirer("ModelConfig")


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of ``LGTCNet`` (policy, value and vector-value networks share it)."""

    dim: int = 2
    """n, dimension of positions and of the velocity action."""
    n_kinds: int = 4
    """K, number of resource kinds (size of the learned kind embedding table)."""
    variant: str = "lgtc"
    """'lgtc': cluster-consensus graph ODE (paper Eq. 6); 'ippo': the consensus-free
    baseline of paper §IV (no state, attention on the current input only)."""
    encoder: str = "relative"
    """'paper': consumer features Phi_m from absolute positions, the same for every agent
    (paper §III.B, literal); 'relative': adds agent-relative pair features P_im that score the
    attention, a learned attention prior and the neighbours' relative positions
    (``lgtc.models.relative``, docs/design.md)."""
    neighbor_scales: tuple[float, ...] = (0.05, 0.1, 0.2)
    """'relative' encoder: initial length scales of the neighbour kernels (learned; empty:
    no neighbour features). See ``relative.NeighborEncoder``."""
    attention_prior: bool = True
    """'relative' encoder: add the learned prior ``w . cues_im`` to the attention logits."""
    feat_dim: int = 32
    """G, width of the consumer features Phi_m and agent features Psi_i (and of Delta; paper:
    64)."""
    state_dim: int = 32
    """F, number of state features per agent (x in R^{N x F}; paper: 64)."""
    encoder_hidden: int = 32
    """Width of phi1 / psi1 (the per-kind element networks of the DeepSets encoders) and of the
    relative encoder's first layers (paper: 64)."""
    unfolds: int = 1
    """U, fixed solver steps per environment step; each is one neighbour exchange, so one
    environment step propagates information U hops. [choice] 1: the paper's agents communicate
    once per 20 Hz step, and the semi-implicit step needs no sub-stepping for stability."""
    ode_step: float = 0.5
    """h, ODE time per unfold (one environment step integrates U * h time units). Any finite
    h > 0 keeps x in [-1, 1] under the semi-implicit scheme (see ``lgtc_cell``)."""
    leak_dominates_coupling: bool = True
    """If True, tau_q = softplus(raw_q) + sum_r |(A^T A)_qr|: Theorem 1's conditions (tau >= 0,
    contraction rate c > 0, invariance of [-1, 1]) hold for every parameter value. If False,
    the paper's literal tau = softplus(raw) >= 0: then c > 0 and the bound on x hold only
    while the regularizer keeps the coupling dominated (see ``regularizer``)."""
    gate: str = "argmax"
    """'lgtc': how the attention picks the gate f of Eq. 6. 'argmax' (the paper): the gate row
    of the consumer with the largest attention; an input then moves the state only when that
    selection flips, and no gradient reaches the attention through f (docs/experiments/
    consensus.md). 'soft': ``f = sum_m Xi_im relu(W Phi_m + b)``,
    the same non-negative gate (Theorem 1's conditions unchanged), continuous in the input."""
    hidden: tuple[int, ...] = (128, 128)
    """Widths of the final MLP applied to the output y (paper: [256, 256])."""
    activation: str = "tanh"
    """Activation of the final MLP ('tanh', 'relu', 'elu', 'silu'); encoders use ReLU."""
    consumer_pool: str = "sum"
    """How Delta pools the consumer features: 'sum' (paper) or 'mean' (magnitude independent
    of M)."""
    v_max: float = 1.0
    """Maximum speed |u|_2 (velocity actions are radially clipped to it, ``clip_velocity``)."""
    log_std_mode: str = "param"
    """'param': state-independent learned log-std per action dim; 'state': a linear head on
    the trunk features, clamped to [log_std_min, log_std_max]."""
    log_std_init: float = -0.5
    """Initial log-std (param mode: its value; state mode: the head's bias)."""
    log_std_min: float = -5.0
    """Lower clamp of the log-std."""
    log_std_max: float = 1.0
    """Upper clamp of the log-std."""
    vector_value_hidden: int = 64
    """Width of the per-consumer pair layer of the vector value head (MOMAPPO)."""
    reg_rate_margin: float = 0.1
    """Margin m_c that the regularizer asks of the contraction rate: c >= m_c."""
    reg_tau_margin: float = 0.0
    """Margin m_tau that the regularizer asks of the leak: tau >= m_tau."""
    reg_sharpness: float = 10.0
    """beta of the regularizer's softplus(beta * (m - c)) / beta (larger: closer to a hinge)."""
    coverage_features: bool = False
    """'relative' encoder: also read each consumer's initial demand and the persistent supply
    present at it (the env's ``observe_coverage``), and the pair cue ``spare_im``: what agent
    i's persistent supply delivers at m beyond the others there (``relative.PairEncoder``;
    docs/design.md, "Events and the adaptation suite"). False: the encoder of the default recipe."""
    presence_features: bool = False
    """'relative' encoder: also read how many agents other than i are at each consumer (the
    env's ``observe_presence``; ``relative.others_present``), as a pair feature and an
    attention cue 'nobody else holds m' (docs/experiments/adaptation.md, fourth round). False:
    the encoder of the default recipe."""
    claim_features: bool = False
    """'relative' encoder: one more message round per step, a claim. Each agent bids for
    every consumer (a learned linear bid on its pair features, its best pair feature over the
    consumers and its attention cues, zero at start) and sends its bids to its neighbours; it
    then reads, per consumer, whether a neighbour outbids it and by how much
    (``relative.neighbour_best_bid``, ``claim_cues``), as two attention-prior cues and an
    added pair feature: which of two free neighbours goes (docs/experiments/adaptation.md,
    fifth round). Not in the deploy protocol (one message round). False: the default encoder."""
    consumer_topk: int | None = None
    """'relative' encoder: each agent's consumer view holds at most k consumers, its k nearest
    (``relative.nearest_consumers``: by ``|d_m - p_i|``, ``min(k, M)`` of them). Its pair
    features, attention prior, attention Xi, gate selection and attended readout are computed
    over those k only, so its cost per agent is O(k) instead of O(M); the per-consumer work
    (Phi, the pooled Delta, the gate table) stays O(M), and what the losses read in consumer
    space (``Aux.xi``, ``Aux.selected``, the vector value) is scattered back to the global
    consumer indices (zero outside the view). None: every agent attends to all M consumers,
    the paper's network (docs/design.md, "Swarm scale")."""

    rank_features: bool = False
    """'relative' encoder: also read, per consumer, how many of the agent's neighbours carry a
    kind it still wants and are closer to it (``relative.carrier_rank``: whether the agent is
    the nearest such carrier it knows of, a one-round auction over the neighbours' messages;
    docs/design.md, "Events and the adaptation suite"). False: the encoder of the default recipe."""

    def __post_init__(self) -> None:
        pos_ints = (
            "dim",
            "n_kinds",
            "feat_dim",
            "state_dim",
            "encoder_hidden",
            "unfolds",
            "vector_value_hidden",
        )
        for name in pos_ints:
            v = getattr(self, name)
            _require(_is_int(v) and v >= 1, name, "an integer >= 1", v)
        _require(self.variant in VARIANTS, "variant", f"one of {VARIANTS}", self.variant)
        _require(self.encoder in ENCODERS, "encoder", f"one of {ENCODERS}", self.encoder)
        _require(self.gate in GATES, "gate", f"one of {GATES}", self.gate)
        self._check_relative_options()
        _require(
            _is_real(self.ode_step) and self.ode_step > 0,
            "ode_step",
            "a finite number > 0 (the semi-implicit step keeps x in [-1, 1] for every h > 0)",
            self.ode_step,
        )
        _require(
            isinstance(self.leak_dominates_coupling, bool),
            "leak_dominates_coupling",
            "True or False",
            self.leak_dominates_coupling,
        )
        _require(
            isinstance(self.hidden, tuple) and all(_is_int(h) and h >= 1 for h in self.hidden),
            "hidden",
            "a tuple of integers >= 1 (possibly empty)",
            self.hidden,
        )
        _require(
            self.activation in ACTIVATIONS, "activation", f"one of {ACTIVATIONS}", self.activation
        )
        _require(
            self.consumer_pool in CONSUMER_POOLS,
            "consumer_pool",
            f"one of {CONSUMER_POOLS}",
            self.consumer_pool,
        )
        _require(
            _is_real(self.v_max) and self.v_max > 0, "v_max", "a finite number > 0", self.v_max
        )
        _require(
            self.log_std_mode in LOG_STD_MODES,
            "log_std_mode",
            f"one of {LOG_STD_MODES}",
            self.log_std_mode,
        )
        for name in ("log_std_init", "log_std_min", "log_std_max", "reg_rate_margin"):
            v = getattr(self, name)
            _require(_is_real(v), name, "a finite number", v)
        _require(
            self.log_std_min < self.log_std_max,
            "log_std_min",
            f"a number < log_std_max={self.log_std_max}",
            self.log_std_min,
        )
        _require(
            self.log_std_min <= self.log_std_init <= self.log_std_max,
            "log_std_init",
            f"a number in [log_std_min={self.log_std_min}, log_std_max={self.log_std_max}]",
            self.log_std_init,
        )
        _require(
            _is_real(self.reg_tau_margin) and self.reg_tau_margin >= 0,
            "reg_tau_margin",
            "a finite number >= 0",
            self.reg_tau_margin,
        )
        _require(
            _is_real(self.reg_sharpness) and self.reg_sharpness > 0,
            "reg_sharpness",
            "a finite number > 0",
            self.reg_sharpness,
        )

    def _check_relative_options(self) -> None:
        """The options of the 'relative' encoder (``__post_init__``)."""
        for name in ("rank_features", "coverage_features", "presence_features", "claim_features"):
            v = getattr(self, name)
            _require(
                isinstance(v, bool) and not (v and self.encoder != "relative"),
                name,
                "True or False (True only with encoder='relative')",
                v,
            )
        _require(
            self.consumer_topk is None
            or (_is_int(self.consumer_topk) and self.consumer_topk >= 1 and self.relative),
            "consumer_topk",
            "None or an integer >= 1 (an integer only with encoder='relative')",
            self.consumer_topk,
        )
        _require(
            isinstance(self.neighbor_scales, tuple)
            and all(_is_real(v) and v > 0 for v in self.neighbor_scales),
            "neighbor_scales",
            "a tuple of finite numbers > 0 (possibly empty)",
            self.neighbor_scales,
        )
        _require(
            isinstance(self.attention_prior, bool),
            "attention_prior",
            "True or False",
            self.attention_prior,
        )

    @property
    def has_state(self) -> bool:
        """Whether the network carries a recurrent team state (only the 'lgtc' variant)."""
        return self.variant == "lgtc"

    @property
    def state_features(self) -> int:
        """Features per agent of the carried state: F for 'lgtc', 0 for 'ippo'."""
        return self.state_dim if self.has_state else 0

    @property
    def hops_per_step(self) -> int:
        """Graph hops an agent's output depends on per environment step: U for 'lgtc' (one
        exchange per unfold; the Psi filter's hop overlaps the first one), 1 for 'ippo'."""
        return self.unfolds if self.has_state else 1

    @property
    def ode_time_per_step(self) -> float:
        """ODE time integrated per environment step, U * h."""
        return self.unfolds * self.ode_step

    @property
    def relative(self) -> bool:
        """Whether the agent-relative encoder is used."""
        return self.encoder == "relative"

    @property
    def neighbor_features(self) -> int:
        """Width of the neighbour features in y (0 without them)."""
        if not (self.relative and self.neighbor_scales):
            return 0
        return len(self.neighbor_scales) * (self.dim + 1) + self.dim + 2

    @property
    def output_dim(self) -> int:
        """Size of y. 'paper': [x, Xi Phi, Delta, p] (lgtc) or [(Xi o Phi)_argmax, Delta, p]
        (ippo). 'relative': [x, Xi P, Xi (d - p), Nb, Delta, p] (no x for ippo)."""
        att = self.feat_dim + (self.dim if self.relative else 0)
        return self.state_features + att + self.neighbor_features + self.feat_dim + self.dim

    @property
    def trunk_dim(self) -> int:
        """Width of the final MLP's last layer (input of the heads)."""
        return self.hidden[-1] if self.hidden else self.output_dim

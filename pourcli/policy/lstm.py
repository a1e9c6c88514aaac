"""The peephole LSTM pouring policy, stepped once per 60 Hz tick in numpy (no torch at run time).

The equations are the paper's (gate order i, f, g, o; i and f see c(t-1), o sees c(t)):

    a = W_ih x(t) + W_hh h(t-1) + b
    i = sigm(a_i + p_i * c(t-1));  f = sigm(a_f + p_f * c(t-1));  g = tanh(a_g)
    c(t) = f * c(t-1) + i * g
    o = sigm(a_o + p_o * c(t));    h(t) = o * tanh(c(t))
    omega(t) = (head_w h(t) + head_b) * y_std + y_mean

x(t) is normalized with the training mean/std before it enters the cell. Dropout only acts in
training, so inference uses h(t) as it is.

The container's description (f_total, H, kappa) is held to the ranges the model was trained on
(`static_ranges`, from the card): outside them a tanh network extrapolates without meaning, and
did so badly. On the wine bottle (H 300 mm against 90-180, up to 890 g against 120-608) a
lr 3e-3 model never started a pour (14 of 15 timed out) and another over-poured by 105 mL; held
to the edge of the ranges the same two models poured within 12-16 mL. A container past the
ranges is thus poured as the nearest one the model knows, which is what GSSP then corrects: a
fine-tune keeps its parent's ranges and learns on its practices held the same way
(`learn.train`), a correction of what the parent did. The target f_2pour is not held: it is the
task, not a description of the world.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from pourcli.policy.base import Observation
from pourcli.task import PourTask

# The order of x(t); the model card records it and loading checks it.
FEATURES = ("theta_deg", "f_g", "f_total_g", "f_2pour_g", "H_mm", "kappa_per_mm")
N_FEATURES = len(FEATURES)
N_DYNAMIC = 2  # theta and f change every tick; the other four are fixed for a pour
STATIC_NAMES = FEATURES[N_DYNAMIC:]
HELD_FEATURES = ("f_total_g", "H_mm", "kappa_per_mm")  # held to the trained ranges (the module doc)
_TANH_ARG_SCALE = (0.5, 0.5, 1.0, 0.5)  # per gate, order i, f, g, o (see `LSTMPolicy.__init__`)
_VIEWS = ("_ifg", "_if", "_i", "_f", "_g", "_o", "_h", "_c")  # views of `LSTMPolicy._a` and `_v`
# Constants of the step as 0-d arrays: a Python float costs a ufunc call ~1 us more to convert.
_HALF, _ONE = np.array(0.5), np.array(1.0)
_V_BIAS, _V_CELL = 2, 3  # in the step's input v = [theta, f, 1, h'(t-1), c(t-1)]
PARAMETER_NAMES = (
    "cell.weight_ih",
    "cell.weight_hh",
    "cell.bias",
    "cell.peep_i",
    "cell.peep_f",
    "cell.peep_o",
    "head.weight",
    "head.bias",
)


@dataclass(frozen=True)
class Normalization:
    """Per-dimension input mean/std and the output scale, as stored in the model card."""

    mean: tuple[float, ...]
    std: tuple[float, ...]
    y_mean: float = 0.0
    y_std: float = 1.0

    def to_json(self) -> dict:
        return {"mean": list(self.mean), "std": list(self.std), "y_mean": self.y_mean, "y_std": self.y_std}

    @classmethod
    def from_json(cls, raw: Mapping) -> Normalization:
        return cls(
            mean=tuple(float(v) for v in raw["mean"]),
            std=tuple(float(v) for v in raw["std"]),
            y_mean=float(raw.get("y_mean", 0.0)),
            y_std=float(raw.get("y_std", 1.0)),
        )


@dataclass(frozen=True)
class PeepholeWeights:
    """The cell and head parameters as float64 numpy arrays (shapes as in ARCHITECTURE.md "Model files")."""

    weight_ih: np.ndarray  # (4H, 6)
    weight_hh: np.ndarray  # (4H, H)
    bias: np.ndarray  # (4H,)
    peep_i: np.ndarray  # (H,)
    peep_f: np.ndarray  # (H,)
    peep_o: np.ndarray  # (H,)
    head_weight: np.ndarray  # (1, H)
    head_bias: np.ndarray  # (1,)

    @property
    def hidden_size(self) -> int:
        return self.weight_hh.shape[1]

    @classmethod
    def from_state_dict(cls, state: Mapping[str, object]) -> PeepholeWeights:
        """From a state_dict whose values are tensors or arrays (anything `np.asarray` takes)."""

        def arr(name: str) -> np.ndarray:
            value = state[name]
            if hasattr(value, "detach"):  # a torch tensor: no torch import needed here
                value = value.detach().cpu().double().numpy()
            return np.array(value, dtype=np.float64)

        return cls(*(arr(name) for name in PARAMETER_NAMES))


def held_ranges(ranges: Mapping[str, Sequence[float]]) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of the four static features: the trained range for the held ones."""
    lo = np.full(len(STATIC_NAMES), -np.inf)
    hi = np.full(len(STATIC_NAMES), np.inf)
    for k, name in enumerate(STATIC_NAMES):
        if name in HELD_FEATURES and name in ranges:
            lo[k], hi[k] = (float(v) for v in ranges[name])
    return lo, hi


class LSTMPolicy:
    """The learned pouring skill as a `Policy`: x(t) from the observation and the task, omega(t) out."""

    independent_pours = True  # reset clears all its state: pours may run side by side (pour_pool)

    name = "lstm"

    def __init__(
        self,
        weights: PeepholeWeights,
        normalization: Normalization,
        model_id: str,
        static_ranges: Mapping[str, Sequence[float]] | None = None,
    ) -> None:
        if weights.weight_ih.shape[1] != N_FEATURES or len(normalization.mean) != N_FEATURES:
            raise ValueError(f"the LSTM policy takes {N_FEATURES} features")
        self.model_id = model_id
        self.weights = weights
        self.normalization = normalization
        n = weights.hidden_size
        mean = np.asarray(normalization.mean, dtype=np.float64)
        std = np.asarray(normalization.std, dtype=np.float64)
        # The i, f, o rows (and peepholes) are halved here: sigmoid(z) = (1 + tanh(z / 2)) / 2, so one
        # tanh call covers i, f and g. Halving is exact in floating point.
        rows = np.repeat(_TANH_ARG_SCALE, n)
        # Normalizing theta and f folds into their weight columns: W (x - m) / s = (W / s) x - W m / s.
        w_dyn = weights.weight_ih[:, :N_DYNAMIC] / std[:N_DYNAMIC] * rows[:, None]
        self._b_dyn = weights.bias * rows - w_dyn @ mean[:N_DYNAMIC]
        self._w_static = weights.weight_ih[:, N_DYNAMIC:] * rows[:, None]
        self._static_mean = mean[N_DYNAMIC:]
        self._static_std = std[N_DYNAMIC:]
        self._static_lo, self._static_hi = held_ranges(static_ranges or {})
        # One matrix product gives every pre-activation: W @ v with v = [theta, f, 1, h'(t-1), c(t-1)] and
        # W = [W_dyn | bias | W_hh / 2 | peepholes of i and f]. On arrays of 16-64 values the numpy calls'
        # overhead is the cost, so the step makes as few calls as it can and no array it can write into
        # a buffer. h' = 2 h: o' = 1 + tanh(z / 2) = 2 o spares the step a halving, and W_hh and the head
        # take h' at half weight (exact).
        self._w = np.zeros((4 * n, _V_CELL + 2 * n))
        self._w[:, :N_DYNAMIC] = w_dyn
        self._w[:, _V_BIAS] = self._b_dyn
        self._w[:, _V_CELL:_V_CELL + n] = 0.5 * weights.weight_hh * rows[:, None]
        self._w[:n, _V_CELL + n:] = np.diag(0.5 * weights.peep_i)  # i and f see c(t-1)
        self._w[n:2 * n, _V_CELL + n:] = np.diag(0.5 * weights.peep_f)
        self._peep_o = 0.5 * weights.peep_o  # o sees c(t)
        self._head_w = 0.5 * weights.head_weight[0] * normalization.y_std
        self._head_b = float(weights.head_bias[0]) * normalization.y_std + normalization.y_mean
        self._n = n
        self._v = np.zeros(_V_CELL + 2 * n)
        self._v[_V_BIAS] = 1.0
        self._a = np.zeros(4 * n)  # the pre-activations, then the gates
        self._tmp = np.zeros(n)
        self._view_gates()

    def _view_gates(self) -> None:
        n, a, v = self._n, self._a, self._v
        self._ifg = a[: 3 * n]
        self._if = a[: 2 * n]
        self._i, self._f, self._g, self._o = a.reshape(4, n)
        self._h, self._c = v[_V_CELL:_V_CELL + n], v[_V_CELL + n:]

    # A copy or a pickle would turn the views into arrays of their own, apart from `_a` and `_v`, and
    # would share the buffers the step writes into: it gets its own buffers and views instead.
    def __getstate__(self) -> dict:
        return {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in self.__dict__.items()
                if k not in _VIEWS}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._view_gates()

    def reset(self, task: PourTask) -> None:
        static = np.asarray(task.static_features, dtype=np.float64)
        if not np.all(np.isfinite(static)):
            raise ValueError(f"the LSTM policy needs a finite target and container (got {tuple(static)})")
        static = np.clip(static, self._static_lo, self._static_hi)
        # The four static features do not change during a pour: their projection joins the bias.
        self._w[:, _V_BIAS] = self._b_dyn + self._w_static @ ((static - self._static_mean) / self._static_std)
        self._v[_V_CELL:] = 0.0  # h(0) = c(0) = 0

    def step(self, obs: Observation) -> float:
        v, a, c, tmp = self._v, self._a, self._c, self._tmp
        v[0], v[1] = obs.angle_deg, obs.weight_g
        self._w.dot(v, out=a)  # the pre-activations, the i, f, o rows halved (the method: np.dot dispatches slower)
        np.tanh(self._ifg, out=self._ifg)
        self._if *= _HALF
        self._if += _HALF  # sigmoid of i and f
        c *= self._f  # c(t) = f c(t-1) + i g
        np.multiply(self._i, self._g, out=tmp)
        c += tmp
        o = self._o
        np.multiply(self._peep_o, c, out=tmp)
        o += tmp
        np.tanh(o, out=o)
        o += _ONE  # o' = 2 o
        h = self._h
        np.tanh(c, out=h)
        h *= o  # h' = 2 h
        return float(self._head_w.dot(h)) + self._head_b

"""
The planning copy of a learned predictor's network: its weights in the planning dtype (bfloat16 where the device
multiplies it fast), made once after each change of the weights, optionally compiled (``torch.compile``).

Planning scores thousands of plans per env step with the same weights, so a low-precision copy pays for itself at
once, while training keeps float32 weights. Only the matrix products and activations run in the planning dtype:
the predictor's normalisation, the state update s + delta and the returns stay float32.
"""

import functools
import time
import warnings
from collections.abc import Callable, Sequence

import torch as th
from torch import nn

# planning_dtype setting -> torch dtype ("auto" is resolved by ``resolve_planning_dtype``)
PLANNING_DTYPES = {"float32": th.float32, "bfloat16": th.bfloat16}


@functools.cache
def cpu_has_fast_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 matrices in hardware (AMX or AVX-512 BF16, read from /proc/cpuinfo)."""
    try:
        with open("/proc/cpuinfo") as file:
            flags = set(next((line for line in file if line.startswith("flags")), "").split())
    except OSError:
        return False
    return bool({"amx_bf16", "avx512_bf16"} & flags) and th.backends.mkldnn.is_available()


def check_planning_dtype(planning_dtype: str) -> None:
    """A clear error for a ``planning_dtype`` setting that is none of the allowed ones."""
    if planning_dtype not in (*PLANNING_DTYPES, "auto"):
        raise ValueError(f"planning_dtype must be one of {[*PLANNING_DTYPES, 'auto']}, got {planning_dtype!r}")


def resolve_planning_dtype(planning_dtype: str, device: th.device | str) -> str:
    """
    The planning dtype a ``planning_dtype`` setting means on ``device``: ``"auto"`` is ``"bfloat16"`` on a CPU with
    AMX or AVX-512 BF16 and on a CUDA device that supports bfloat16, ``"float32"`` elsewhere. ``"bfloat16"`` asked
    for by name on a CPU without them is kept, with a warning: its products are many times slower there.
    """
    check_planning_dtype(planning_dtype)
    device = th.device(device)
    if planning_dtype == "bfloat16" and device.type == "cpu" and not cpu_has_fast_bfloat16():
        warnings.warn(
            "planning_dtype='bfloat16' on a CPU without AMX or AVX-512 BF16: its bfloat16 products are emulated, "
            "many times slower than float32 (25x measured); planning_dtype='auto' picks float32 here",
            stacklevel=2,
        )
    if planning_dtype != "auto":
        return planning_dtype
    if device.type == "cuda":
        return "bfloat16" if th.cuda.is_bf16_supported() else "float32"
    return "bfloat16" if device.type == "cpu" and cpu_has_fast_bfloat16() else "float32"


@functools.cache
def _activation(activation_fn: type[nn.Module]) -> nn.Module:
    """
    The activation, in place where it can be (SELU, ReLU, SiLU, ELU...): one memory pass fewer per layer. One
    instance per class, so that the compiled network's guards see the same object after every new copy.
    """
    try:
        return activation_fn(inplace=True)
    except TypeError:
        return activation_fn()


def _mlp(
    features: th.Tensor,
    hidden: Sequence[tuple[th.Tensor, th.Tensor]],
    heads: Sequence[tuple[th.Tensor, th.Tensor]],
    activation: nn.Module,
) -> tuple[th.Tensor, ...]:
    """
    The hidden layers (``addmm`` for 2-D inputs, ``baddbmm`` for an ensemble's 3-D ones), then every head on the
    last hidden layer, each output as float32.

    :param features: ``(batch, in)`` or ``(ensemble_size, batch, in)``, in the weights' dtype
    :param hidden: (weight ``(in, out)`` or ``(ensemble_size, in, out)``, bias) per hidden layer
    :param heads: the same for each head
    """
    product = th.addmm if features.dim() == 2 else th.baddbmm
    h = features
    for weight, bias in hidden:
        h = activation(product(bias, h, weight))
    return tuple(product(bias, h, weight).float() for weight, bias in heads)


@functools.cache
def _compiled_mlp() -> Callable:
    # one compiled function per process: the weights are its arguments, so a new copy after a fit reuses the code
    return th.compile(_mlp)


# wall seconds of the first compiled call of each network signature in this process: what compiling it cost
_COMPILE_SECONDS: dict[tuple, float] = {}


class PlanningNetwork:
    """
    An inference-only copy of an MLP (hidden layers, then heads on the last hidden layer) in ``dtype``.

    :param hidden: the hidden layers: ``nn.Linear`` or modules with ``weight (ensemble_size, in, out)`` and ``bias``
    :param heads: the output layers, the same kinds, each applied to the last hidden layer (None: left out)
    :param activation_fn: the activation between layers
    :param dtype: the weights' and the products' dtype
    :param compile: run the network through ``torch.compile`` (compiled once per process and input rank; the batch
        dimension is dynamic, so populations that change size do not recompile)
    """

    def __init__(
        self,
        hidden: Sequence[nn.Module],
        heads: Sequence[nn.Module | None],
        activation_fn: type[nn.Module],
        dtype: th.dtype,
        compile: bool = False,
    ):
        self.dtype, self.compile = dtype, compile
        self.hidden = [self._copy(layer) for layer in hidden]
        self.heads = [None if head is None else self._copy(head) for head in heads]
        self.activation = _activation(activation_fn)
        self._signatures: set[tuple] = set()

    def _copy(self, layer: nn.Module) -> tuple[th.Tensor, th.Tensor]:
        """(weight as the right operand of the product, bias), detached copies in ``dtype``."""
        weight = layer.weight.detach()
        if isinstance(layer, nn.Linear):
            weight = weight.T
        return weight.to(self.dtype, copy=True).contiguous(), layer.bias.detach().to(self.dtype, copy=True)

    def __call__(self, features: th.Tensor, heads: Sequence[int]) -> tuple[th.Tensor, ...]:
        """
        :param features: the network's input, ``(batch, in)`` or ``(ensemble_size, batch, in)``, float32
        :param heads: which heads to compute (indices into ``heads``)
        :return: their outputs as float32, ``(*batch, out)`` each
        """
        features = features.to(self.dtype)
        chosen = [self.heads[index] for index in heads]
        if not self.compile:
            return _mlp(features, self.hidden, chosen, self.activation)
        th._dynamo.mark_dynamic(features, features.dim() - 2)
        signature = (
            features.dim(),
            self.dtype,
            type(self.activation),
            tuple(tuple(weight.shape) for weight, _ in (*self.hidden, *chosen)),
        )
        self._signatures.add(signature)
        started = time.perf_counter()
        outputs = _compiled_mlp()(features, self.hidden, chosen, self.activation)
        _COMPILE_SECONDS.setdefault(signature, time.perf_counter() - started)
        return outputs

    @property
    def compile_seconds(self) -> float:
        """Seconds this process spent compiling the signatures this network was called with (0 without compile)."""
        return sum(_COMPILE_SECONDS.get(signature, 0.0) for signature in self._signatures)

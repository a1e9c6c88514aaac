"""The hand-written Adam is torch's (same weights to the bit, without importing torch._dynamo); the warm-up."""

from __future__ import annotations

import subprocess
import sys

import torch

from pourcli.learn.adam import Adam
from pourcli.learn.peephole import PouringNet


def _train(make_optimizer, steps: int = 25) -> dict[str, torch.Tensor]:
    torch.manual_seed(3)
    net = PouringNet(hidden_size=8, dropout=0.5)
    x, y = torch.randn(40, 5, 6), torch.randn(40, 5)
    opt = make_optimizer(net.parameters())
    for _ in range(steps):
        opt.zero_grad()
        loss = ((net(x) - y) ** 2).mean()
        loss.backward()
        opt.step()
    return {k: v.clone() for k, v in net.state_dict().items()}


def test_same_weights_as_torch_adam_to_the_bit() -> None:
    ours = _train(lambda p: Adam(p, lr=3e-3))
    theirs = _train(lambda p: torch.optim.Adam(p, lr=3e-3))
    start = PouringNet(hidden_size=8)
    assert any(not torch.equal(ours[k], v) for k, v in start.state_dict().items())  # it trained
    for k, v in theirs.items():
        assert torch.equal(ours[k], v), k


def test_training_does_not_import_the_compiler() -> None:
    code = ("import sys, torch\nfrom pourcli.learn.adam import Adam\n"
            "p = torch.nn.Parameter(torch.ones(3)); opt = Adam([p], lr=0.1)\n"
            "(p ** 2).sum().backward(); opt.step()\nprint('torch._dynamo' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_warm_up_loads_the_compiled_kernels() -> None:
    """GSSP's `meanwhile`: after it a fine-tune finds the kernels' machine code loaded in this process."""
    code = ("from pourcli.learn import cell_kernels\nfrom pourcli.learn.train import warm_up\n"
            "loaded = lambda: sum(len(getattr(f, 'signatures', ())) for f in vars(cell_kernels).values())\n"
            "before = loaded(); warm_up(); print(before, loaded())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    before, after = map(int, out.stdout.split())
    assert before == 0 < after

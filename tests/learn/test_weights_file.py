"""Reading weights.pt without torch (`learn.ptfile`), and the refusals that must keep working."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from pourcli import workspace
from pourcli.learn import registry
from pourcli.learn.card import ModelCard
from pourcli.learn.peephole import PouringNet
from pourcli.learn.ptfile import UnsupportedWeights, read_state_dict
from pourcli.policy.lstm import Normalization

SHIPPED = workspace.shipped_models_dir() / registry.DEFAULT_MODEL_ID / registry.WEIGHTS


def assert_same(state: dict[str, np.ndarray], reference: dict[str, torch.Tensor]) -> None:
    assert list(state) == list(reference)
    for name, tensor in reference.items():
        assert state[name].dtype == np.float64
        np.testing.assert_array_equal(state[name], tensor.double().numpy())


def test_the_shipped_weights_read_as_torch_reads_them() -> None:
    assert_same(read_state_dict(SHIPPED), torch.load(SHIPPED, weights_only=True))


def test_views_offsets_and_dtypes_read_as_torch_reads_them(tmp_path: Path) -> None:
    base = torch.arange(60, dtype=torch.float32).reshape(6, 10)
    state = {
        "transposed": base.t(),  # strides (1, 10)
        "slice": base[2:5, 3:7],  # an offset into a shared storage
        "shared": base,
        "double": torch.randn(3, 2, dtype=torch.float64),
        "half": torch.randn(4, dtype=torch.float16),
        "empty": torch.empty(0, 3),
        "scalar": torch.tensor(2.5),
    }
    path = tmp_path / "w.pt"
    torch.save(state, path)
    assert_same(read_state_dict(path), torch.load(path, weights_only=True))


def card() -> ModelCard:
    return ModelCard(id="W1", normalization=Normalization(mean=(0.0,) * 6, std=(1.0,) * 6))


def test_a_saved_model_loads_without_torch_identically(tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = PouringNet()
    registry.save_model(card(), net.state_dict())
    model = registry.load_model("W1")
    assert_same(model.state_dict, net.state_dict())
    code = (
        "import sys; from pourcli.learn import registry\n"
        "registry.load_model('W1').policy()\n"
        "print(json.dumps(sorted(m for m in ('torch', 'scipy', 'numba') if m in sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", "import json\n" + code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == []


def rewrite_pickle(path: Path, data: bytes) -> None:
    """`path` with its data.pkl replaced (the rest of the archive kept)."""

    def replace_pickle(entries: dict[str, bytes]) -> None:
        entries[next(n for n in entries if n.endswith("/data.pkl"))] = data

    rewrite_entries(path, replace_pickle)


class Evil:
    def __reduce__(self):
        return (print, ("pwned",))  # any callable: the reader must never call it


def test_a_tampered_pickle_is_refused_by_both_readers(tmp_path: Path, capsys) -> None:
    registry.save_model(card(), PouringNet().state_dict())
    path = workspace.models_dir() / "W1" / registry.WEIGHTS
    rewrite_pickle(path, pickle.dumps({"cell.weight_ih": Evil()}, protocol=2))
    with pytest.raises(UnsupportedWeights, match="print in the pickle"):
        read_state_dict(path)
    with pytest.raises(registry.ModelError, match=r"tampered with\); refused") as e:
        registry.load_model("W1")
    assert "\n" not in str(e.value)
    assert "pwned" not in capsys.readouterr().out


def rewrite_entries(path: Path, change) -> None:
    with zipfile.ZipFile(path) as src:
        entries = {n: src.read(n) for n in src.namelist()}
    change(entries)
    with zipfile.ZipFile(path, "w") as dst:
        for name, content in entries.items():
            dst.writestr(name, content)


def drop_storages(entries: dict[str, bytes]) -> None:
    for name in [n for n in entries if "/data/" in n]:
        del entries[name]


def shorten_storages(entries: dict[str, bytes]) -> None:
    for name in [n for n in entries if "/data/" in n]:
        entries[name] = entries[name][:4]


def empty_pickle(entries: dict[str, bytes]) -> None:
    entries[next(n for n in entries if n.endswith("/data.pkl"))] = b"\x80\x02"


@pytest.mark.parametrize("change", [drop_storages, shorten_storages, empty_pickle])
def test_a_damaged_file_is_unsupported_not_a_crash(tmp_path: Path, change) -> None:
    path = tmp_path / "w.pt"
    torch.save({"a": torch.ones(3)}, path)
    rewrite_entries(path, change)
    with pytest.raises(UnsupportedWeights):
        read_state_dict(path)


def test_a_file_that_is_no_zip_is_unsupported(tmp_path: Path) -> None:
    path = tmp_path / "w.pt"
    path.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(UnsupportedWeights):
        read_state_dict(path)


def test_non_finite_weights_are_refused(tmp_path: Path) -> None:
    state = PouringNet().state_dict()
    state["cell.peep_o"][3] = float("nan")
    registry.save_model(card(), state)
    with pytest.raises(registry.ModelError, match="cell.peep_o holds NaN"):
        registry.load_model("W1")


def test_a_legacy_torch_file_falls_back_to_torch(tmp_path: Path) -> None:
    net = PouringNet()
    registry.save_model(card(), net.state_dict())
    path = workspace.models_dir() / "W1" / registry.WEIGHTS
    torch.save(net.state_dict(), path, _use_new_zipfile_serialization=False)
    with pytest.raises(UnsupportedWeights):
        read_state_dict(path)
    assert_same(registry.load_model("W1").state_dict, net.state_dict())

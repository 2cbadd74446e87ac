"""Checkpoint compatibility with the official files, safe loading, and the weights cache (path + URL)."""

from __future__ import annotations

import functools
import hashlib
import http.server
import json
import threading
from collections import OrderedDict
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from mcfx.cli import main as cli_main
from mcfx.engines.checkpoints import (
    MANIFEST_PATH,
    build_model,
    default_weights_dir,
    find_installed,
    install,
    list_installed,
    load_checkpoint,
    load_manifest,
    official_name,
)
from mcfx.errors import McfxError

SPEC = Path(__file__).resolve().parents[2] / "shared" / "spec" / "official-state-dict.txt"
PARAMS = {3: 5_357_730, 6: 5_376_546, 7: 5_382_818}


def official_random_state(num_input: int, seed: int = 0) -> OrderedDict:
    """A state dict built from the official key table (not from our model): names, shapes, dtypes,
    random values; running_var positive as in any real file."""
    if not SPEC.is_file():
        pytest.skip(f"official key table not found at {SPEC}")
    g = torch.Generator().manual_seed(seed)
    state = OrderedDict()
    for line in SPEC.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        _, key, shape, dtype, kind = line.split("\t")
        dims = () if shape == "scalar" else tuple(int(s) for s in shape.split("x"))
        if key == "seq.0.weight":
            dims = (128, num_input, 7, 7)
        if kind == "bn_count":
            state[key] = torch.tensor(1234, dtype=torch.int64)
        elif kind == "bn_var":
            state[key] = 0.5 + torch.rand(dims, generator=g)
        else:
            state[key] = 0.05 * torch.randn(dims, generator=g)
    return state


@pytest.fixture(scope="module")
def saved(tmp_path_factory) -> dict[int, Path]:
    root = tmp_path_factory.mktemp("ckpt")
    paths = {}
    for c in (3, 6, 7):
        paths[c] = root / f"official_like_inc_{c}.pth"
        torch.save(official_random_state(c, seed=c), paths[c])
    return paths


@pytest.mark.parametrize("num_input", [3, 6, 7])
def test_official_layout_loads_strictly_and_runs(saved, num_input):
    raw = torch.load(saved[num_input], weights_only=True)
    assert len(raw) == 781
    learnable = sum(v.numel() for k, v in raw.items()
                    if not k.endswith(("running_mean", "running_var", "num_batches_tracked")))
    assert learnable == PARAMS[num_input]

    ckpt = load_checkpoint(saved[num_input])
    assert ckpt.num_input == num_input
    model = build_model(ckpt)
    for key, value in model.state_dict().items():  # values land where the file put them
        assert torch.equal(value, raw[key]), key
    with torch.no_grad():
        log_depth, conf = model(torch.rand(1, num_input, 64, 64))
    assert log_depth.shape == (1, 1, 64, 64) and torch.isfinite(log_depth).all()


def test_module_prefix_and_missing_num_batches_tracked(saved, tmp_path):
    raw = torch.load(saved[7], weights_only=True)
    prefixed = OrderedDict(("module." + k, v) for k, v in raw.items())
    bare = OrderedDict((k, v) for k, v in raw.items() if not k.endswith("num_batches_tracked"))
    assert len(bare) == 626
    both = OrderedDict(("module." + k, v) for k, v in bare.items())
    wrapped = {"state_dict": bare}
    for name, state in [("prefixed", prefixed), ("bare", bare), ("both", both), ("wrapped", wrapped)]:
        path = tmp_path / f"{name}.pth"
        torch.save(state, path)
        model = build_model(path)
        assert torch.equal(model.state_dict()["pred_layer.weight"], raw["pred_layer.weight"]), name


def _expect_refusal(tmp_path, state, match: str):
    path = tmp_path / "bad.pth"
    torch.save(state, path)
    with pytest.raises(McfxError, match=match):
        load_checkpoint(path)


def test_wrong_keys_shapes_and_channels_are_refused(saved, tmp_path):
    raw = torch.load(saved[6], weights_only=True)
    missing = OrderedDict(raw)
    del missing["seq.3.list.1.0.convs.3.3.weight"]
    _expect_refusal(tmp_path, missing, "1 missing keys")
    extra = OrderedDict(raw, **{"extra.weight": torch.zeros(3)})
    _expect_refusal(tmp_path, extra, "unexpected keys")
    reshaped = OrderedDict(raw)
    reshaped["pred_layer.weight"] = torch.zeros(1, 32, 3, 3)
    _expect_refusal(tmp_path, reshaped, "pred_layer.weight has shape")
    five = OrderedDict(raw)
    five["seq.0.weight"] = torch.zeros(128, 5, 7, 7)
    _expect_refusal(tmp_path, five, "5 input channels")
    nan = OrderedDict(raw)
    nan["seq.0.bias"] = torch.full((128,), float("nan"))
    _expect_refusal(tmp_path, nan, "NaN")
    _expect_refusal(tmp_path, [torch.zeros(1)], "does not hold a state dict")
    _expect_refusal(tmp_path, {"seq.0.weight": "text"}, "non-tensor")


def test_non_checkpoint_files_are_refused(tmp_path):
    text = tmp_path / "notes.pth"
    text.write_text("this is not a checkpoint\n")
    empty = tmp_path / "empty.pth"
    empty.write_bytes(b"")
    for path in (text, empty):
        with pytest.raises(McfxError, match="is not a PyTorch checkpoint"):
            load_checkpoint(path)
    with pytest.raises(McfxError, match="does not exist"):
        load_checkpoint(tmp_path / "absent.pth")


class _RunsCode:
    """Unpickling this runs code (creates a marker file) -- what a malicious checkpoint would do."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').close()",))


def test_malicious_pickle_is_refused_without_running(tmp_path):
    marker = tmp_path / "code_ran"
    path = tmp_path / "evil.pth"
    torch.save({"seq.0.weight": _RunsCode(marker)}, path)
    with pytest.raises(McfxError, match="refused for safety"):
        load_checkpoint(path)
    with pytest.raises(McfxError, match="refused for safety"):
        install(path, tmp_path / "weights")
    assert not marker.exists()
    assert list((tmp_path / "weights").iterdir()) == []  # nothing left behind
    # the file really is hostile: an unsafe load would have run its code
    torch.load(path, weights_only=False)
    assert marker.exists()


def test_install_from_path_list_and_no_silent_overwrite(saved, tmp_path):
    weights = tmp_path / "weights"
    item = install(saved[7], weights)
    assert item.name == official_name(7) == "best_depth_Ours_Bilinear_inc_7_net_G.pth"
    stored = weights / item.name
    assert stored.read_bytes() == saved[7].read_bytes()
    assert item.sha256 == hashlib.sha256(saved[7].read_bytes()).hexdigest()
    assert json.loads((weights / "installed.json").read_text())[item.name]["sha256"] == item.sha256
    assert [i.name for i in list_installed(weights)] == [item.name]
    assert find_installed(7, weights) == stored and find_installed(3, weights) is None

    again = install(saved[7], weights)  # identical bytes: a no-op
    assert again.sha256 == item.sha256
    other = tmp_path / "other_inc_7.pth"
    torch.save(official_random_state(7, seed=99), other)
    with pytest.raises(McfxError, match="already installed"):
        install(other, weights)
    assert stored.read_bytes() == saved[7].read_bytes()
    replaced = install(other, weights, force=True)
    assert replaced.sha256 == hashlib.sha256(other.read_bytes()).hexdigest() != item.sha256
    assert sorted(p.name for p in weights.iterdir()) == ["best_depth_Ours_Bilinear_inc_7_net_G.pth", "installed.json"]


@pytest.fixture()
def http_root(tmp_path):
    """An http.server on 127.0.0.1 (free port) serving a folder, in a thread, shut down afterwards."""
    root = tmp_path / "served"
    root.mkdir()

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(root)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield root, f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)


def test_install_from_url(saved, http_root, tmp_path):
    root, base = http_root
    (root / official_name(3)).write_bytes(saved[3].read_bytes())
    (root / "junk.pth").write_text("<html>not found</html>")
    weights = tmp_path / "weights"

    item = install(f"{base}/{official_name(3)}", weights)
    assert item.num_input == 3 and item.source.startswith(base)
    assert item.sha256 == hashlib.sha256(saved[3].read_bytes()).hexdigest()
    assert build_model(weights / official_name(3)).num_input == 3

    with pytest.raises(McfxError, match="HTTP 404"):
        install(f"{base}/missing.pth", weights)
    with pytest.raises(McfxError, match="not a PyTorch checkpoint"):
        install(f"{base}/junk.pth", weights)
    assert sorted(p.name for p in weights.iterdir()) == [official_name(3), "installed.json"]


def test_cache_location_env_override(monkeypatch, tmp_path):
    monkeypatch.setenv("MCFX_HOME", str(tmp_path / "home"))
    assert default_weights_dir() == tmp_path / "home" / "weights"
    monkeypatch.delenv("MCFX_HOME")
    assert default_weights_dir() == Path.home() / ".cache" / "mcfx" / "weights"


def test_manifest_agrees_with_code():
    manifest = load_manifest(MANIFEST_PATH)
    entries = {e["num_input"]: e for e in manifest["checkpoints"]}
    assert sorted(entries) == [3, 6, 7]
    for c, e in entries.items():
        assert e["name"] == official_name(c)
        assert e["parameters"] == PARAMS[c]
        assert e["url"] == manifest["url_pattern"].replace("<name>", e["name"])
        assert e["url"].startswith("https://storage.googleapis.com/mannequinchallenge-data/checkpoints/")
        assert e["sha256"] is None  # the authors publish none; we do not invent one


def test_cli_install_and_list(saved, tmp_path, monkeypatch):
    monkeypatch.setenv("MCFX_HOME", str(tmp_path / "home"))
    runner = CliRunner()
    result = runner.invoke(cli_main, ["weights", "list", "--json"])
    assert result.exit_code == 0 and json.loads(result.output)["installed"] == []
    result = runner.invoke(cli_main, ["weights", "install", str(saved[6]), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["name"] == official_name(6)
    listed = json.loads(runner.invoke(cli_main, ["weights", "list", "--json"]).output)
    assert [i["num_input"] for i in listed["installed"]] == [6]
    bad = tmp_path / "bad.pth"
    bad.write_text("nope")
    result = runner.invoke(cli_main, ["weights", "install", str(bad)])
    assert result.exit_code == 2 and "not a PyTorch checkpoint" in result.output

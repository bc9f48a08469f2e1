"""`models import` makes a transformers SegFormer folder a project checkpoint (same logits,
source statistics over the stated images) that a swarm flies; bad folders are one clear error."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from skyseg_edge.data import FLOODNET_CLASSES
from skyseg_edge.models import create, load_checkpoint
from skyseg_edge.models.pretrained import read_hf_segformer
from skyseg_edge.models.segformer import SEGFORMER_CONFIGS
from skyseg_edge.training.imports import stats_views
from skyseg_edge.training.trainer import source_statistics
from swarm_support import processes_mentioning, random_weights

transformers = pytest.importorskip("transformers")
safetensors_torch = pytest.importorskip("safetensors.torch")

torch.set_num_threads(2)
#: The stated images of the import: the first 2 leader views of a 2-scene synthetic train split.
STATS_SPEC, STATS_VIEWS = "synthetic:0:2", 2
#: Parity of the network itself: transformers with the checkpoint's (fp16-stored) weights.
PARITY_ATOL = 1e-4


def hf_config(name: str, **overrides):
    config = SEGFORMER_CONFIGS[name]
    return transformers.SegformerConfig(
        hidden_sizes=list(config.hidden_sizes), depths=list(config.depths),
        decoder_hidden_size=config.decoder_hidden_size, **overrides)


def skyseg_edge(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(["nice", sys.executable, "-m", "skyseg_edge", *args], capture_output=True, text=True,
                          timeout=timeout)


def one_error_line(stderr: str) -> str:
    lines = stderr.splitlines()
    assert len(lines) == 1 and "error:" in lines[0] and "Traceback" not in stderr, stderr
    return lines[0]


@pytest.fixture(scope="module")
def hf_segformer(tmp_path_factory):
    """A random transformers SegFormer-B0 with FloodNet's 10 classes, written by save_pretrained."""
    torch.manual_seed(0)
    config = hf_config("segformer-b0", num_labels=len(FLOODNET_CLASSES), attn_implementation="eager",
                       id2label=dict(enumerate(FLOODNET_CLASSES)),
                       label2id={name: i for i, name in enumerate(FLOODNET_CLASSES)})
    hf = transformers.SegformerForSemanticSegmentation(config).eval()
    hf.decode_head.batch_norm.running_mean.normal_(0.0, 0.1)
    hf.decode_head.batch_norm.running_var.uniform_(0.5, 2.0)
    directory = tmp_path_factory.mktemp("hf") / "segformer-b0-floodnet"
    hf.save_pretrained(directory)
    return hf, directory


@pytest.fixture(scope="module")
def imported(hf_segformer, tmp_path_factory):
    _, directory = hf_segformer
    output = tmp_path_factory.mktemp("imported") / "leader.pt"
    completed = skyseg_edge("models", "import", str(directory), "--output", str(output), "--dataset", STATS_SPEC,
                            "--stats-views", str(STATS_VIEWS), "--threads", "1")
    return output, completed


def test_models_import_writes_a_checkpoint_of_the_folders_model_and_classes(imported, hf_segformer):
    output, completed = imported
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.startswith(f"wrote {output}: segformer-b0, source statistics over 2 leader views")
    checkpoint = load_checkpoint(output)
    assert checkpoint.model_name == "segformer-b0" and checkpoint.class_names == FLOODNET_CLASSES
    assert checkpoint.training["imported_from"] == str(hf_segformer[1].resolve())
    assert checkpoint.training["norm_stats_from"] == {"dataset": STATS_SPEC, "split": "train", "views": "leader",
                                                      "images": STATS_VIEWS, "image_hw": [400, 600]}


def test_imported_checkpoint_gives_the_same_logits_as_transformers(imported, hf_segformer):
    hf, _ = hf_segformer
    ours = load_checkpoint(imported[0]).model
    pixel_values = torch.randn((1, 3, 400, 600), generator=torch.Generator().manual_seed(1))
    stored = transformers.SegformerForSemanticSegmentation(hf.config).eval()
    stored.load_state_dict({k: v.half().float() if v.is_floating_point() else v for k, v in hf.state_dict().items()})
    with torch.inference_mode():
        got = ours(pixel_values).logits
        expected = stored(pixel_values).logits
        original = hf(pixel_values).logits
    assert got.shape == expected.shape == (1, len(FLOODNET_CLASSES), 100, 150)
    assert (got - expected).abs().max() <= PARITY_ATOL
    # Against the fp32 original, only the checkpoint's fp16 storage differs.
    assert (got - original).abs().max() <= 1e-2 * original.abs().max()


def test_imported_source_statistics_are_those_of_the_stated_images(imported, hf_segformer):
    _, directory = hf_segformer
    model = create("segformer-b0", len(FLOODNET_CLASSES))
    model.load_state_dict(read_hf_segformer(directory).state_dict, strict=True)
    expected = source_statistics(model, stats_views(STATS_SPEC, "train", "leader", STATS_VIEWS))
    stored = load_checkpoint(imported[0]).norm_stats
    ln_names = {name for name, m in model.named_modules() if isinstance(m, torch.nn.LayerNorm)}
    assert {key.rsplit(".", 1)[0] for key in stored} == ln_names
    for key, value in expected.items():
        torch.testing.assert_close(stored[key], value, rtol=0, atol=0, msg=key)


@pytest.mark.slow
def test_an_imported_checkpoint_flies_in_a_swarm(imported, tmp_path):
    _, follower = random_weights(tmp_path)
    out = tmp_path / "mission"
    completed = skyseg_edge("swarm", "--frames", "1", "--followers", "1", "--out", str(out), "--quiet",
                            "--no-pictures", "--leader-weights", str(imported[0]), "--follower-weights", str(follower),
                            timeout=400)
    assert completed.returncode == 0, completed.stdout + completed.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 1 and summary["frames_complete"] == 1
    assert summary["config"]["leader_weights"] == str(imported[0])
    assert not processes_mentioning(str(out))


def test_models_import_refuses_a_mit_encoder_and_an_unknown_variant(tmp_path):
    encoder = tmp_path / "mit-b0"
    transformers.SegformerForImageClassification(hf_config("segformer-b0", num_labels=3)).save_pretrained(encoder)
    completed = skyseg_edge("models", "import", str(encoder), "--output", str(tmp_path / "a.pt"), timeout=120)
    assert completed.returncode == 2
    assert "MiT encoder without a decode head" in one_error_line(completed.stderr)
    other = tmp_path / "other"
    transformers.SegformerForSemanticSegmentation(transformers.SegformerConfig(
        hidden_sizes=[16, 32, 64, 128], num_labels=3)).save_pretrained(other)
    completed = skyseg_edge("models", "import", str(other), "--output", str(tmp_path / "b.pt"), timeout=120)
    assert completed.returncode == 2
    line = one_error_line(completed.stderr)
    assert "hidden_sizes [16, 32, 64, 128]" in line and "none of this project's segformer-b0" in line
    assert not (tmp_path / "a.pt").exists() and not (tmp_path / "b.pt").exists()


def test_the_import_commands_default_is_trainings():
    from skyseg_edge.commands.models import DEFAULT_STATS_VIEWS
    from skyseg_edge.training import TrainConfig

    assert DEFAULT_STATS_VIEWS == TrainConfig().stats_views

"""Pretrained starts (`train --init`, `models.pretrained`): a MiT encoder or a transformers
SegFormer folder written by save_pretrained, torchvision's MobileNetV2 weights file; what does
not fit is one clear error."""

from __future__ import annotations

import pytest
import torch

from skyseg_edge.data import FLOODNET_CLASSES
from skyseg_edge.models import create
from skyseg_edge.models.pretrained import PretrainedError, init_from_pretrained
from skyseg_edge.models.segformer import SEGFORMER_CONFIGS

transformers = pytest.importorskip("transformers")
safetensors_torch = pytest.importorskip("safetensors.torch")


def hf_config(name: str, **overrides):
    config = SEGFORMER_CONFIGS[name]
    return transformers.SegformerConfig(
        hidden_sizes=list(config.hidden_sizes), depths=list(config.depths),
        decoder_hidden_size=config.decoder_hidden_size, **overrides)


@pytest.fixture(scope="module")
def hf_segformer(tmp_path_factory):
    """A random transformers SegFormer-B0 with FloodNet's 10 classes, written by save_pretrained."""
    torch.manual_seed(0)
    hf = transformers.SegformerForSemanticSegmentation(hf_config("segformer-b0", num_labels=len(FLOODNET_CLASSES)))
    directory = tmp_path_factory.mktemp("hf") / "segformer-b0"
    hf.save_pretrained(directory)
    return hf, directory


def test_init_from_a_mit_encoder_loads_the_encoder_and_keeps_a_fresh_decoder(tmp_path):
    torch.manual_seed(0)
    mit = transformers.SegformerForImageClassification(hf_config("segformer-b0", num_labels=1000))
    mit.save_pretrained(tmp_path / "mit")
    model = create("segformer-b0", 23)
    fresh_decoder = {k: v.clone() for k, v in model.state_dict().items() if k.startswith("decode_head.")}
    report = init_from_pretrained(model, tmp_path / "mit")
    theirs = safetensors_torch.load_file(tmp_path / "mit" / "model.safetensors")  # the checkpoint's names
    encoder = [k for k in model.state_dict() if k.startswith("segformer.encoder.")]
    assert report["kind"] == "transformers segformer encoder" and report["tensors"] == len(encoder)
    for key in encoder:
        torch.testing.assert_close(model.state_dict()[key], theirs[key], rtol=0, atol=0, msg=key)
    for key, value in fresh_decoder.items():
        torch.testing.assert_close(model.state_dict()[key], value, rtol=0, atol=0, msg=key)


def test_init_takes_a_decode_head_of_the_same_classes_only(hf_segformer):
    _, directory = hf_segformer
    same = create("segformer-b0", len(FLOODNET_CLASSES))
    assert init_from_pretrained(same, directory)["kind"] == "transformers segformer with its decode head"
    theirs = safetensors_torch.load_file(directory / "model.safetensors")
    torch.testing.assert_close(same.state_dict()["decode_head.classifier.weight"],
                               theirs["decode_head.classifier.weight"], rtol=0, atol=0)
    other = create("segformer-b0", 23)
    assert init_from_pretrained(other, directory)["kind"] == "transformers segformer encoder"
    with pytest.raises(PretrainedError, match="holds a segformer-b0, not the segformer-b1"):
        init_from_pretrained(create("segformer-b1", 10), directory)


def torchvision_mobilenet_v2_state_dict() -> dict[str, torch.Tensor]:
    """A state dict with the names and shapes of torchvision's `mobilenet_v2()` (features.0 ..
    features.17 are DeepLabv3+'s backbone, features.18 the 1280-channel conv, classifier.1 the
    ImageNet head), random values."""
    generator = torch.Generator().manual_seed(3)
    backbone = create("deeplabv3plus-mobilenetv2", 10).backbone.state_dict()
    tensors = {k: (torch.randn(v.shape, generator=generator) if v.is_floating_point() else v + 7)
               for k, v in backbone.items()}
    tensors.update({"features.18.0.weight": torch.randn(1280, 320, 1, 1), "features.18.1.weight": torch.ones(1280),
                    "features.18.1.bias": torch.zeros(1280), "features.18.1.running_mean": torch.zeros(1280),
                    "features.18.1.running_var": torch.ones(1280),
                    "features.18.1.num_batches_tracked": torch.tensor(0),
                    "classifier.1.weight": torch.randn(1000, 1280), "classifier.1.bias": torch.zeros(1000)})
    return tensors


def test_init_from_torchvision_mobilenet_v2_loads_the_backbone(tmp_path):
    tensors = torchvision_mobilenet_v2_state_dict()
    torch.save(tensors, tmp_path / "mobilenet_v2.pth")
    model = create("deeplabv3plus-mobilenetv2", 23)
    report = init_from_pretrained(model, tmp_path / "mobilenet_v2.pth")
    assert report["kind"] == "torchvision mobilenet_v2 backbone"
    own = model.state_dict()
    assert report["tensors"] == sum(1 for k in own if k.startswith("backbone."))
    for key, value in tensors.items():
        if key.startswith("features.") and int(key.split(".")[1]) < 18:
            torch.testing.assert_close(own[f"backbone.{key}"], value, rtol=0, atol=0, msg=key)


@pytest.mark.parametrize(("remove", "replace", "message"), [
    ("features.18.", None, "not torchvision's mobilenet_v2 weights"),
    (None, "features.3.conv.0.0.weight", r"is \(1, 1, 1, 1\), deeplabv3plus-mobilenetv2 has \(144, 24, 1, 1\)"),
])
def test_init_refuses_a_file_that_is_not_torchvisions_mobilenet_v2(tmp_path, remove, replace, message):
    tensors = torchvision_mobilenet_v2_state_dict()
    if remove:
        tensors = {k: v for k, v in tensors.items() if not k.startswith(remove)}
    if replace:
        tensors[replace] = torch.zeros(1, 1, 1, 1)
    torch.save(tensors, tmp_path / "weights.pth")
    with pytest.raises(PretrainedError, match=message):
        init_from_pretrained(create("deeplabv3plus-mobilenetv2", 10), tmp_path / "weights.pth")


def test_init_from_a_checkpoint_of_the_project_fine_tunes_its_whole_model(tmp_path):
    """The same model and classes: every tensor, decoder included (fp16 values, as saved); other
    classes: the backbone only; another model: refused."""
    from skyseg_edge.models import save_checkpoint

    torch.manual_seed(5)
    trained = create("deeplabv3plus-mobilenetv2", 10)
    save_checkpoint(tmp_path / "trained.pt", trained, class_names=FLOODNET_CLASSES)
    model = create("deeplabv3plus-mobilenetv2", 10)
    report = init_from_pretrained(model, tmp_path / "trained.pt")
    assert report["kind"] == "skyseg-edge checkpoint"
    assert report["tensors"] == len(model.state_dict())
    for key, value in trained.state_dict().items():
        expected = value.half().float() if value.is_floating_point() else value
        torch.testing.assert_close(model.state_dict()[key], expected, rtol=0, atol=0, msg=key)

    other_classes = create("deeplabv3plus-mobilenetv2", 23)
    fresh_head = {k: v.clone() for k, v in other_classes.state_dict().items() if not k.startswith("backbone.")}
    report = init_from_pretrained(other_classes, tmp_path / "trained.pt")
    assert report["kind"] == "skyseg-edge checkpoint (backbone only: other classes)"
    for key, value in fresh_head.items():
        torch.testing.assert_close(other_classes.state_dict()[key], value, rtol=0, atol=0, msg=key)
    with pytest.raises(PretrainedError, match="holds a deeplabv3plus-mobilenetv2, not the segformer-b1"):
        init_from_pretrained(create("segformer-b1", 10), tmp_path / "trained.pt")

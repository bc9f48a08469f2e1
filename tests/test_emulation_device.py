"""Device profiles: the FLOP-based latency model against the paper's TX2 figures."""

from __future__ import annotations

import pytest

from skyseg_edge.emulation import flops_table
from skyseg_edge.emulation.calibrate import COUNT_COMMAND, predictions, render_table
from skyseg_edge.emulation.device import (
    DEVICE_PROFILES,
    PAPER_TX2_LATENCIES,
    TX2_MAXN_GPU_GHZ,
    TX2_MAXQ_GPU_GHZ,
    get_device_profile,
    model_family,
    model_gflops,
)

MAXN = DEVICE_PROFILES["tx2-maxn"]
SDD_HW = (400, 600)
HIGH_RES_HW = (800, 1200)


def test_calibration_points_are_reproduced():
    assert MAXN.inference_ms("segformer-b1", SDD_HW, wall_ms=1.0) == pytest.approx(374.333)
    assert MAXN.inference_ms("deeplabv3plus-mobilenetv2", SDD_HW, wall_ms=1.0) == pytest.approx(172.614)


def test_high_resolution_single_uav_figures_are_predicted():
    """Documented errors (docs/emulation.md): SegFormer-B1 +3.8 %, DeepLabv3+ -17.7 %."""
    errors = {p.label: p.error for p in predictions(MAXN) if not p.calibrates}
    assert errors["SDD single UAV, SegFormer-B1 1200x800"] == pytest.approx(0.038, abs=0.005)
    assert errors["SDD single UAV, DeepLabv3+ 1200x800"] == pytest.approx(-0.177, abs=0.005)


def test_every_paper_figure_is_either_calibration_or_validation():
    roles = [point.calibrates for point in PAPER_TX2_LATENCIES]
    assert roles.count(True) == 2 and roles.count(False) == 6
    assert all(p.predicted_ms > 0 for p in predictions(MAXN))


def test_segformer_latency_grows_faster_than_pixels_and_deeplab_about_as_fast():
    def growth(model_name: str) -> float:
        return MAXN.inference_ms(model_name, HIGH_RES_HW, 0.0) / MAXN.inference_ms(model_name, SDD_HW, 0.0)

    segformer_ratio = growth("segformer-b1")
    deeplab_ratio = growth("deeplabv3plus-mobilenetv2")
    assert segformer_ratio > 5.0  # 4x the pixels, attention grows with their square
    assert deeplab_ratio == pytest.approx(4.0, rel=0.01)


def test_other_segformers_use_the_segformer_calibration():
    b1 = MAXN.inference_ms("segformer-b1", SDD_HW, 0.0)
    b2 = MAXN.inference_ms("segformer-b2", SDD_HW, 0.0)
    assert b2 / b1 == pytest.approx(model_gflops("segformer-b2", SDD_HW) / model_gflops("segformer-b1", SDD_HW))


def test_stored_flops_match_the_reference_figures():
    """DESIGN section 4: SegFormer-B1 27.8 GFLOPs and DeepLabv3+ 48.6 GFLOPs at 600x400."""
    assert model_gflops("segformer-b1", SDD_HW) == pytest.approx(27.8, rel=0.01)
    assert model_gflops("deeplabv3plus-mobilenetv2", SDD_HW) == pytest.approx(48.6, rel=0.01)


@pytest.mark.parametrize("model_name", sorted(flops_table.FLOPS))
def test_flops_between_stored_sizes_follow_the_pixel_polynomial(model_name):
    stored = flops_table.FLOPS[model_name]
    between = model_gflops(model_name, (500, 700))
    assert model_gflops(model_name, (400, 600)) < between < model_gflops(model_name, (600, 800))
    for size_hw, flops in stored.items():
        height, width = size_hw
        # One pixel off a stored size goes through the fit; it stays within 3 % of the count.
        assert model_gflops(model_name, (height + 1, width)) == pytest.approx(flops / 1e9, rel=0.03)


def test_maxq_scales_maxn_by_the_gpu_clock_ratio():
    maxq = get_device_profile("tx2-maxq")
    ratio = maxq.inference_ms("segformer-b1", SDD_HW, 0.0) / MAXN.inference_ms("segformer-b1", SDD_HW, 0.0)
    assert ratio == pytest.approx(TX2_MAXN_GPU_GHZ / TX2_MAXQ_GPU_GHZ)
    assert ratio == pytest.approx(1.53, abs=0.01)


def test_host_device_time_is_wall_time():
    host = get_device_profile("host")
    assert host.is_wall_clock
    assert host.inference_ms("segformer-b1", SDD_HW, wall_ms=412.5) == 412.5


def test_unknown_names_are_clear_errors():
    with pytest.raises(ValueError, match="unknown device profile 'tx1'.*tx2-maxn, tx2-maxq, host"):
        get_device_profile("tx1")
    with pytest.raises(ValueError, match="no device latency model for 'resnet50'"):
        MAXN.inference_ms("resnet50", SDD_HW, 0.0)
    with pytest.raises(ValueError, match="input size must be positive"):
        model_gflops("segformer-b1", (0, 600))


def test_the_table_renders_as_the_module_it_was_loaded_from():
    rendered = render_table(flops_table.FLOPS, flops_table.NUM_CLASSES)
    namespace: dict = {}
    exec(rendered, namespace)
    assert namespace["FLOPS"] == flops_table.FLOPS


def test_the_stored_table_matches_the_models_today():
    """The table is counted once; this catches a model change that was not re-counted."""
    models = pytest.importorskip("skyseg_edge.models")
    assert set(flops_table.FLOPS) == set(models.MODEL_NAMES)
    for name in ("segformer-b1", "deeplabv3plus-mobilenetv2"):
        assert models.family(name) == model_family(name)
        model = models.create(name, num_classes=flops_table.NUM_CLASSES)
        assert models.count_flops(model, (200, 300)) == flops_table.FLOPS[name][(200, 300)], (
            f"re-run: {COUNT_COMMAND}"
        )

import numpy as np
import pytest
import torch

from skyseg_edge.adapt import (
    BnStatistics,
    PeerStatsBank,
    RobustBatchNorm2d,
    adapt_batch_norms,
    aggregate_statistics,
    record_bn_statistics,
)
from skyseg_edge.adapt.bn import FLOAT16_MAX
from skyseg_edge.models import IMAGE_POOLING_BN, bn_layout, create

SIZE = (64, 96)


def follower_model(seed=0):
    torch.manual_seed(seed)
    return create("deeplabv3plus-mobilenetv2", num_classes=10).eval()


def images(count, seed, shift=0.0):
    generator = torch.Generator().manual_seed(seed)
    return [torch.randn(1, 3, *SIZE, generator=generator) + shift for _ in range(count)]


@pytest.fixture(scope="module")
def source_stats():
    return record_bn_statistics(follower_model(), images(3, seed=0))


def test_every_bn_layer_is_swapped_in_layout_order(source_stats):
    model = follower_model()
    layout = bn_layout(model)
    adaptation = adapt_batch_norms(model, source_stats)
    assert len(adaptation.layers) == 60 and layout.total_channels == 17_872
    assert all(isinstance(model.get_submodule(name), RobustBatchNorm2d) for name in layout.names)
    assert bn_layout(model) == layout


def test_image_pooling_branch_works_at_batch_one_and_keeps_its_statistics(source_stats):
    assert f"{IMAGE_POOLING_BN}.mean" not in source_stats
    model = follower_model()
    pooling_before = model.get_submodule(IMAGE_POOLING_BN).running_mean.clone()
    adapt_batch_norms(model, source_stats)
    with torch.inference_mode():
        logits = model(images(1, seed=5)[0]).logits
    assert torch.isfinite(logits).all()
    assert torch.equal(model.get_submodule(IMAGE_POOLING_BN).running_mean, pooling_before)


def test_exported_statistics_are_the_papers_payload(source_stats):
    model = follower_model()
    adaptation = adapt_batch_norms(model, source_stats)
    with torch.inference_mode():
        model(images(1, seed=6)[0])
    stats = adaptation.local_statistics()
    assert stats.means.dtype == np.float16 and stats.variances.dtype == np.float16
    assert stats.means.shape == (17_872,) and stats.data_bytes == 71_488
    assert stats.fingerprint == bn_layout(model).fingerprint
    first = adaptation.layers[0]
    assert np.allclose(stats.means[: first.num_features], first.local_mean.numpy(), rtol=1e-3, atol=1e-3)


def test_three_followers_exchanging_statistics_end_with_the_papers_formula(source_stats):
    alpha = 0.05
    models = [follower_model() for _ in range(3)]
    adaptations = [adapt_batch_norms(m, source_stats, alpha, aggregation="mean") for m in models]
    banks = [PeerStatsBank() for _ in models]
    expected = [[layer.running_mean.clone() for layer in a.layers] for a in adaptations]
    expected_var = [[layer.running_var.clone() for layer in a.layers] for a in adaptations]
    streams = [images(3, seed=10 + i, shift=0.3 * i) for i in range(3)]
    for frame in range(3):
        shared = []
        for i, (model, adaptation) in enumerate(zip(models, adaptations)):
            peers = [s for _, s in banks[i].for_frame(frame)]
            assert len(peers) == (0 if frame == 0 else 2)
            adaptation.use_peer_statistics(peers)
            with torch.inference_mode():
                model(streams[i][frame])
            for layer_index, layer in enumerate(adaptation.layers):
                if adaptation.layout.names[layer_index] != IMAGE_POOLING_BN:
                    mean = torch.stack([layer.local_mean] + [p[0] for p in layer.peer_statistics]).mean(0)
                    var = torch.stack([layer.local_var] + [p[1] for p in layer.peer_statistics]).mean(0)
                    expected[i][layer_index] = (1 - alpha) * expected[i][layer_index] + alpha * mean
                    expected_var[i][layer_index] = (1 - alpha) * expected_var[i][layer_index] + alpha * var
            shared.append(adaptation.local_statistics())
        for sender, stats in enumerate(shared):
            for receiver, bank in enumerate(banks):
                if receiver != sender:
                    bank.put(sender, frame, stats)
    for i, adaptation in enumerate(adaptations):
        for layer_index, layer in enumerate(adaptation.layers):
            assert torch.allclose(layer.running_mean, expected[i][layer_index], atol=1e-6)
            assert torch.allclose(layer.running_var, expected_var[i][layer_index], atol=1e-6)
    # Peers pull each other together: the followers' statistics differ less than without sharing.
    alone = follower_model()
    alone_adaptation = adapt_batch_norms(alone, source_stats, alpha)
    for frame in range(3):
        with torch.inference_mode():
            alone(streams[2][frame])
    spread_shared = (adaptations[2].layers[0].running_mean - adaptations[0].layers[0].running_mean).abs().mean()
    spread_alone = (alone_adaptation.layers[0].running_mean - adaptations[0].layers[0].running_mean).abs().mean()
    assert spread_shared < spread_alone


def test_the_median_takes_each_channels_middle_value_from_whichever_contribution_holds_it():
    values = torch.tensor([[1.0, 9.0, 5.0],
                           [5.0, 1.0, 9.0],
                           [9.0, 5.0, 1.0]])
    assert torch.equal(aggregate_statistics(values, "median"), torch.tensor([5.0, 5.0, 5.0]))
    assert torch.equal(aggregate_statistics(values[[2, 0, 1]], "median"), torch.tensor([5.0, 5.0, 5.0]))


def test_the_median_of_an_even_count_is_the_mean_of_the_two_middle_values():
    two = torch.tensor([[1.0, -4.0], [3.0, 8.0]])
    assert torch.equal(aggregate_statistics(two, "median"), torch.tensor([2.0, 2.0]))
    four = torch.tensor([[0.0], [10.0], [2.0], [100.0]])
    assert torch.equal(aggregate_statistics(four, "median"), torch.tensor([6.0]))


def test_the_mean_is_the_papers_plain_mean():
    values = torch.tensor([[1.0, 2.0], [2.0, 4.0], [6.0, 0.0]])
    assert torch.allclose(aggregate_statistics(values, "mean"), torch.tensor([3.0, 2.0]))
    with pytest.raises(ValueError, match="mean, median"):
        aggregate_statistics(values, "trimmed")


def test_one_extreme_contribution_of_three_moves_the_median_only_within_the_honest_ones():
    honest = torch.tensor([[0.2, -1.0, 3.0], [0.4, -0.5, 2.0]])
    for extreme in (FLOAT16_MAX, -FLOAT16_MAX):
        values = torch.cat([honest, torch.full((1, 3), extreme)])
        median = aggregate_statistics(values, "median")
        assert torch.all(median >= honest.min(0).values) and torch.all(median <= honest.max(0).values)
        assert aggregate_statistics(values, "mean").abs().min() > FLOAT16_MAX / 4


def one_layer(aggregation, alpha=0.5):
    torch.manual_seed(3)
    batch_norm = torch.nn.BatchNorm2d(2).eval()
    return RobustBatchNorm2d(batch_norm, torch.zeros(2), torch.ones(2), alpha=alpha, aggregation=aggregation)


def test_a_layer_takes_the_median_of_its_local_statistics_and_its_peers_means_and_variances_apart():
    layer = one_layer("median")
    x = torch.tensor([[[[1.0, 3.0]], [[10.0, 10.0]]]])  # local: means (2, 10), variances (1, 0)
    layer.peer_statistics = [(torch.tensor([4.0, FLOAT16_MAX]), torch.tensor([FLOAT16_MAX, 2.0])),
                             (torch.tensor([-FLOAT16_MAX, 12.0]), torch.tensor([0.5, 8.0]))]
    with torch.inference_mode():
        layer(x)
    # Per channel, the middle of (local, peer 1, peer 2); the means' and the variances' middle
    # come from different contributions. Running = 0.5 * source + 0.5 * median.
    assert torch.allclose(layer.running_mean, 0.5 * torch.tensor([0.0, 0.0]) + 0.5 * torch.tensor([2.0, 12.0]))
    assert torch.allclose(layer.running_var, 0.5 * torch.tensor([1.0, 1.0]) + 0.5 * torch.tensor([1.0, 2.0]))


def test_the_aggregation_is_a_choice_of_the_adaptation(source_stats):
    for rule in ("mean", "median"):
        adaptation = adapt_batch_norms(follower_model(), source_stats, aggregation=rule)
        assert {layer.aggregation for layer in adaptation.layers} == {rule}
    with pytest.raises(ValueError, match="unknown BN aggregation"):
        one_layer("trimmed")


def test_while_running_equals_source_statistics_the_layers_are_the_trained_ones(source_stats):
    trained = follower_model()
    for module in trained.modules():  # trained statistics unlike the per-image source ones
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
    adapted = follower_model()
    adapted.load_state_dict(trained.state_dict())
    adaptation = adapt_batch_norms(adapted, source_stats)
    adaptation.set_adapting(False)
    x = images(1, seed=7)[0]
    with torch.inference_mode():
        torch.testing.assert_close(adapted(x).logits, trained(x).logits, rtol=1e-4, atol=1e-4)
    # A shift of the running statistics moves the normalisation by the same amount.
    first = adaptation.layers[0]
    first.running_mean.add_(0.25)
    first.running_var.mul_(2.0)
    mean, var = first.normalisation_statistics()
    torch.testing.assert_close(mean, first.trained_mean + 0.25)
    ratio = (2.0 * first.source_var + first.eps) / (first.source_var + first.eps)
    torch.testing.assert_close(var, (first.trained_var + first.eps) * ratio - first.eps)


def test_adaptation_moves_statistics_toward_a_shifted_input(source_stats):
    model = follower_model()
    adaptation = adapt_batch_norms(model, source_stats)
    first = adaptation.layers[0]
    shifted = images(6, seed=20, shift=1.5)
    with torch.inference_mode():
        model(shifted[0])
    target = first.local_mean.clone()
    distances = [(first.source_mean - target).abs().mean()]
    for x in shifted[1:]:
        with torch.inference_mode():
            model(x)
        distances.append((first.running_mean - target).abs().mean())
    assert all(b < a for a, b in zip(distances, distances[1:]))
    adaptation.reset()
    assert torch.equal(first.running_mean, first.source_mean)


def test_foreign_layouts_are_refused(source_stats):
    adaptation = adapt_batch_norms(follower_model(), source_stats)
    foreign = BnStatistics(np.zeros(17_872, np.float16), np.ones(17_872, np.float16), "0" * 16)
    with pytest.raises(ValueError, match="layout"):
        adaptation.use_peer_statistics([foreign])
    short = BnStatistics(np.zeros(10, np.float16), np.ones(10, np.float16), adaptation.layout.fingerprint)
    with pytest.raises(ValueError, match="10 channels"):
        adaptation.use_peer_statistics([short])


def statistics(value):
    return BnStatistics(np.full(4, value, np.float16), np.ones(4, np.float16), "f")


def test_bank_uses_frame_t_statistics_from_frame_t_plus_one_and_drops_old_ones():
    bank = PeerStatsBank(max_age_frames=1)
    bank.put(2, 5, statistics(5))
    assert bank.for_frame(5) == []
    assert [peer for peer, _ in bank.for_frame(6)] == [2]
    assert bank.for_frame(7) == []
    bank.put(3, 6, statistics(6))
    bank.put(2, 6, statistics(6.5))
    assert [(p, float(s.means[0])) for p, s in bank.for_frame(7)] == [(2, 6.5), (3, 6.0)]
    assert float(bank.for_frame(6)[0][1].means[0]) == 5.0
    assert bank.has(2, 5) and not bank.has(3, 5)


def test_bank_age_is_configurable():
    bank = PeerStatsBank(max_age_frames=3)
    bank.put(1, 2, statistics(2))
    assert [p for p, _ in bank.for_frame(5)] == [1]
    assert bank.for_frame(6) == []


def test_the_mission_option_names_the_rule_travels_to_every_node_and_defaults_to_the_papers_mean():
    import argparse

    from skyseg_edge.config import DEFAULT_BN_AGGREGATION, MissionConfig, add_mission_arguments, mission_config_from_args

    parser = argparse.ArgumentParser()
    add_mission_arguments(parser)
    assert mission_config_from_args(parser.parse_args([])).bn_aggregation == DEFAULT_BN_AGGREGATION == "mean"
    config = mission_config_from_args(parser.parse_args(["--bn-aggregation", "median"]))
    assert config.bn_aggregation == "median"
    assert mission_config_from_args(parser.parse_args(config.to_args())) == config
    with pytest.raises(SystemExit):
        parser.parse_args(["--bn-aggregation", "trimmed"])
    assert MissionConfig().bn_aggregation == "mean"

"""The link model against the kernel: TCP through a tbf-shaped veth pair between two namespaces."""

from __future__ import annotations

import pytest

from bench import kernel
from skyseg_edge.netns.namespaces import add_namespace, netns_unavailable_reason, remove_namespaces

pytestmark = pytest.mark.netns

#: The issue's bound for model against kernel.
TOLERANCE = 0.10


@pytest.fixture
def own_namespaces_removed():
    """Whatever happens in the test, no namespace of this process is left behind."""
    reason = netns_unavailable_reason("the kernel check")
    if reason:
        pytest.skip(reason)
    yield
    remove_namespaces(kernel.list_own_namespaces())
    assert kernel.list_own_namespaces() == []


def test_result_and_bn_stat_messages_take_the_modelled_time(own_namespaces_removed):
    try:
        result = kernel.run_kernel_check(goodput_bit_s=24e6)
    except RuntimeError as error:
        if "netns add" in str(error):
            pytest.skip(f"network namespaces unavailable here: {error}")
        raise
    assert result.total_error == pytest.approx(0.0, abs=TOLERANCE), kernel.format_result(result)
    for message in result.messages:
        assert message.transit_error == pytest.approx(0.0, abs=TOLERANCE), kernel.format_result(result)
    assert kernel.list_own_namespaces() == []


def test_namespaces_are_removed_when_setup_fails(own_namespaces_removed, monkeypatch):
    def failing_tc(self):
        add_namespace(self.sender_ns)
        raise RuntimeError("tc failed")

    monkeypatch.setattr(kernel.ShapedVethPair, "_create", failing_tc)
    with pytest.raises(RuntimeError, match="tc failed"):
        with kernel.ShapedVethPair(tbf_rate_bit_s=1_000_000):
            pass
    assert kernel.list_own_namespaces() == []

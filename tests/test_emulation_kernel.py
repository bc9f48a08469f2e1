"""The link model against the kernel: TCP through a tbf-shaped veth pair between two namespaces."""

from __future__ import annotations

import pytest

from skyseg_edge.emulation import kernel_check

pytestmark = pytest.mark.netns

#: The issue's bound for model against kernel.
TOLERANCE = 0.10


@pytest.fixture
def own_namespaces_removed():
    """Whatever happens in the test, no namespace of this process is left behind."""
    reason = kernel_check.netns_unavailable_reason()
    if reason:
        pytest.skip(reason)
    yield
    kernel_check.remove_namespaces(kernel_check.list_own_namespaces())
    assert kernel_check.list_own_namespaces() == []


def test_result_and_bn_stat_messages_take_the_modelled_time(own_namespaces_removed):
    try:
        result = kernel_check.run_kernel_check(goodput_bit_s=24e6)
    except RuntimeError as error:
        if "netns add" in str(error):
            pytest.skip(f"network namespaces unavailable here: {error}")
        raise
    assert result.total_error == pytest.approx(0.0, abs=TOLERANCE), kernel_check.format_result(result)
    for message in result.messages:
        assert message.transit_error == pytest.approx(0.0, abs=TOLERANCE), kernel_check.format_result(result)
    assert kernel_check.list_own_namespaces() == []


def test_namespaces_are_removed_when_setup_fails(own_namespaces_removed, monkeypatch):
    def failing_tc(self):
        kernel_check._run("ip", "netns", "add", self.sender_ns)
        raise RuntimeError("tc failed")

    monkeypatch.setattr(kernel_check.ShapedVethPair, "_create", failing_tc)
    with pytest.raises(RuntimeError, match="tc failed"):
        with kernel_check.ShapedVethPair(tbf_rate_bit_s=1_000_000):
            pass
    assert kernel_check.list_own_namespaces() == []

"""The emulation's command-line options."""

from __future__ import annotations

import argparse

import pytest

from skyseg_edge.emulation.options import EmulationSettings, add_emulation_arguments


def test_command_line_options(capsys):
    parser = argparse.ArgumentParser()
    add_emulation_arguments(parser)
    settings = EmulationSettings.from_args(
        parser.parse_args(
            ["--board", "tx2-maxq", "--link", "rate=24mbit,shared=no", "--pace", "realtime", "--cores", "0-1"]
        )
    )
    assert (settings.device.name, settings.link.rate_bit_s, settings.link.sharing) == ("tx2-maxq", 24e6, "link")
    assert (settings.pace, settings.cores) == ("realtime", (0, 1))
    defaults = EmulationSettings.from_args(parser.parse_args([]))
    assert (defaults.device.name, defaults.link.name, defaults.pace) == ("tx2-maxn", "ideal", "off")
    assert (defaults.threads, defaults.cores) == (None, ())
    with pytest.raises(SystemExit):
        parser.parse_args(["--link", "rate=24"])
    assert "bad rate '24'" in capsys.readouterr().err

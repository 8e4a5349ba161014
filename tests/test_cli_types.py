"""The argparse types hil and lut-gen share (specfmt.cli_types): one message for one
mistake, whichever command line it is made on."""
import pytest

from hil import cli as hil_cli
from lut_gen import cli as lut_cli


def _usage_error(main, argv, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    return capsys.readouterr().err.strip().splitlines()[-1]


def test_both_command_lines_refuse_a_bad_count_alike(capsys):
    hil = _usage_error(hil_cli.main, ["sweep", "--scenario", "s.toml", "--workers", "two"], capsys)
    lut = _usage_error(lut_cli.main, ["verify", "spec.toml", "t.flut", "--points", "two"], capsys)
    assert hil.endswith("argument --workers: not an integer: 'two'")
    assert lut.endswith("argument --points: not an integer: 'two'")
    neg = _usage_error(hil_cli.main, ["tune", "--workers", "-1"], capsys)
    assert neg.endswith("argument --workers: must be >= 0, got '-1'")

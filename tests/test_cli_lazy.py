"""`hil` imports only the verb it runs (in an emulated guest every module costs ~40x its host
time), and says the same as when it built every verb's parser."""
import argparse

import pytest
from fresh_imports import modules_after

from hil import cli


def _verbs(parser):
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices


@pytest.fixture
def eager(monkeypatch):
    monkeypatch.setenv("COLUMNS", "100")      # argparse wraps help to the terminal's width
    return cli.build_parser()


@pytest.mark.parametrize("verb", [None, *cli.VERBS])
def test_the_lazy_parser_says_what_the_full_one_says(eager, verb):
    lazy = cli.build_parser(verb, lazy=True)
    assert lazy.format_help() == eager.format_help()
    if verb:
        assert _verbs(lazy)[verb].format_help() == _verbs(eager)[verb].format_help()
        assert _verbs(lazy)[verb].get_default("func") is not None


def test_the_table_names_each_verb_its_module_registers(eager):
    assert list(_verbs(eager)) == list(cli.VERBS)


@pytest.mark.parametrize("argv, verb", [(["run", "--scenario", "x"], "run"), (["-h"], None),
                                        (["-h", "sweep"], "sweep"), (["bogus"], None), ([], None)])
def test_the_verb_is_the_first_word_that_is_no_option(argv, verb):
    assert cli.verb_of(argv) == verb


def test_help_and_run_import_no_other_verb():
    loaded = modules_after("from hil import cli\n"
                           "cli.build_parser(None, lazy=True).format_help()\n"
                           "cli.build_parser('run', lazy=True).parse_args(['run', '--scenario', 'x'])")
    assert "hil.commands.run" in loaded
    heavy = {"numpy", "can", "cantools", "hil.commands.sweep", "hil.bus.gateway",
             "hil.report.live", "hil.report.mcap_export", "hil.sandbox.cli"}
    assert not heavy & loaded

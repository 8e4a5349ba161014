"""What a new user's mistakes get: a warning or one refusal line, never silence."""
from pathlib import Path

import pytest

from hil.commands import sweep
from hil.run import runner
from hil.cli import build_parser as hil_parser
from hil.cli import main as hil_main
from lut_gen.cli import main as lut_main

ROOT = Path(__file__).resolve().parent.parent
SMOKE = str(ROOT / "scenarios" / "short_smoke.toml")
PAPER = ROOT / "specs" / "paper_fis.toml"
TIPPER = str(ROOT / "tests" / "data" / "fis" / "tipper.fis")


def _err(capsys):
    return capsys.readouterr().err


def test_a_table_from_another_spec_is_warned_of(paper_flut, tmp_path, capsys):
    other = tmp_path / "other.toml"
    other.write_text(PAPER.read_text() + "\n# tuned\n")
    assert runner.warn_spec_mismatch(paper_flut, other)
    assert "was not built from" in _err(capsys)
    assert not runner.warn_spec_mismatch(paper_flut, PAPER)
    assert _err(capsys) == ""


def test_a_spec_without_the_gain_outputs_is_refused_not_an_unchecked_bound(tmp_path):
    assert lut_main(["import-fis", TIPPER, "-o", str(tmp_path / "t.toml")]) == 0
    with pytest.raises(runner.UserError, match="no output kx, ky, kth"):
        runner.gain_bounds(tmp_path / "t.toml")


def test_sweep_help_says_where_the_table_comes_from():
    sub = next(a for a in hil_parser()._actions if hasattr(a, "choices") and a.choices
               and "sweep" in a.choices).choices["sweep"]
    help_ = next(a.help for a in sub._actions if "--table" in a.option_strings)
    assert "build/paper.flut" in help_          # what _table does without --table, --spec


def test_sweep_warns_when_its_cases_are_the_same_run(tmp_path, capsys, monkeypatch,
                                                    paper_flut):
    """short_smoke has a noiseless pose sensor: without --vary every case is one run."""
    monkeypatch.setattr(sweep, "_start_client", lambda args: (_ for _ in ()).throw(
        runner.UserError("stop here")))
    argv = ["sweep", "--scenario", SMOKE, "--mc", "2", "--table", str(paper_flut),
            "--out", str(tmp_path)]
    assert hil_main(argv) == 2
    err = _err(capsys)
    assert "warning: the 2 cases of short_smoke are the same run" in err
    assert hil_main(argv + ["--vary", "start.e_y=-0.1:0.1"]) == 2
    assert "same run" not in _err(capsys)


@pytest.mark.parametrize("argv, says", [
    (["gateway", "--interface", "virtual", "--fault", "drop=0.1"], "invalid choice: 'virtual'"),
    (["gateway", "--fault", "drpo=0.1"], "unknown fault 'drpo'"),
])
def test_gateway_mistakes_are_one_line(argv, says, capsys):
    try:
        rc = hil_main(argv)
    except SystemExit as exc:       # argparse's own refusal
        rc = exc.code
    assert rc == 2
    err = _err(capsys)
    assert says in err and "Traceback" not in err and "CAN support" not in err


def test_eval_outside_a_tables_range_warns(tmp_path, capsys):
    assert lut_main(["import-fis", TIPPER, "-o", str(tmp_path / "t.toml")]) == 0
    assert lut_main(["build", str(tmp_path / "t.toml"), "-o", str(tmp_path / "t.flut")]) == 0
    _err(capsys)
    assert lut_main(["eval", str(tmp_path / "t.flut"), "--input", "service=30",
                     "--input", "food=8"]) == 0
    assert "service = 30 is outside the table's range [0, 10]" in _err(capsys)
    assert lut_main(["eval", str(tmp_path / "t.flut"), "--input", "service=3",
                     "--input", "food=8"]) == 0
    assert "outside" not in _err(capsys)


def test_compare_backend_without_sandbox_is_refused(paper_flut, tmp_path, capsys):
    assert hil_main(["compare", "--scenario", SMOKE, "--interface", "virtual", "--table",
                     str(paper_flut), "--spec", str(PAPER), "--backend", "uml",
                     "--out", str(tmp_path / "c")]) == 2
    assert "add --sandbox" in _err(capsys)


def test_build_tol_beyond_the_range_is_refused(tmp_path, capsys):
    assert lut_main(["build", str(PAPER), "--tol", "2", "-o", str(tmp_path / "x.flut")]) == 2
    assert "--tol 2" in _err(capsys) and not (tmp_path / "x.flut").exists()


def test_a_zoomed_log_axis_gets_readable_ticks_inside_its_view():
    """tune's front.png zoom panel: the ticks of the data's whole span left one in view."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil.report import plots
    fig, ax = plt.subplots()
    ax.plot([1.0, 100.0], [1.0, 2.0])
    ax.set_xlim(20.0, 30.0)
    plots.readable_log_x(ax, (20.0, 30.0))
    ticks = [t for t in ax.xaxis.get_majorticklocs() if 20.0 <= t <= 30.0]
    plt.close(fig)
    assert len(ticks) >= 4


def test_tune_titles_count_in_words():
    from hil.studies.tune_report import _count
    assert (_count(1, "case"), _count(2, "case")) == ("1 case", "2 cases")

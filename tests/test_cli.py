import subprocess
import sys
import time

import pytest


def test_help_lists_commands_and_is_fast():
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "adapt", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    for name in ("demo", "adapt", "mesh", "simulate", "click", "prototype", "batch"):
        assert name in out.stdout
    assert time.perf_counter() - t < 10  # sanity only; real start-up figures live in benchmarks/


def test_cli_imports_no_heavy_modules():
    code = (
        "import sys; from adapt.cli import build_parser; build_parser();"
        "heavy=[m for m in ('numpy','scipy','trimesh','cv2','OpenImageIO','embreex') if m in sys.modules];"
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_every_option_and_argument_of_every_command_has_help():
    import argparse

    from adapt.cli import build_parser

    def walk(parser, where):
        for a in parser._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sub in a.choices.items():
                    yield from walk(sub, f"{where} {name}")
            elif not isinstance(a, (argparse._HelpAction, argparse._VersionAction)):
                yield where, a

    missing = [f"{where}: {a.option_strings or a.dest}" for where, a in walk(build_parser(), "headfit")
               if not a.help or a.help == argparse.SUPPRESS]
    assert missing == []


def test_every_command_spells_its_output_flag_o_output():
    import argparse

    from adapt.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    flags = {name: [a.option_strings for a in p._actions if "-o" in a.option_strings]
             for name, p in sub.choices.items()}
    for name in ("adapt", "mesh", "simulate", "export", "animate", "batch", "demo"):
        assert flags[name] == [["-o", "--output"]], (name, flags[name])


def test_a_negative_number_list_works_as_typed():
    from adapt.cli import _join_number_lists

    assert _join_number_lists(["simulate", "m.obj", "--pose", "-10,5,0", "-o", "x"]) == [
        "simulate", "m.obj", "--pose=-10,5,0", "-o", "x"]
    assert _join_number_lists(["--pose", "-1.5e1, 2,-3"]) == ["--pose=-1.5e1, 2,-3"]
    assert _join_number_lists(["-o", "-1,2"]) == ["-o", "-1,2"]  # short options are left alone
    assert _join_number_lists(["--pose", "10,5,0"]) == ["--pose", "10,5,0"]


def test_library_errors_name_parameters_and_the_cli_adds_its_flags(capsys):
    """The library's messages name no command-line flag; the command adds its own spelling."""
    from adapt.batch.runner import run_batch
    from adapt.cli import main
    from headfit.errors import HeadfitError

    with pytest.raises(HeadfitError) as e:
        run_batch(".", "out", workers=0)
    assert "--" not in e.value.message and e.value.options == ("workers",)
    assert main(["batch", ".", "-o", "nowhere-out", "-j", "0"]) == 2
    assert capsys.readouterr().err.rstrip().endswith("got 0 (--jobs)")

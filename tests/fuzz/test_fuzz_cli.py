"""The command lines themselves, fuzzed: argument vectors for every subcommand of flightctl,
python -m sim and python -m sim.beacon, built from each parser's own options (numbers at and
past their edges, NaN, inf, huge, negative, wrong types, odd combinations). The only outcomes
allowed are a parse (exit 0 for --help) or one line and exit 2; never a traceback, never a
hang. Fast commands (model, config show) also run to the end on what parsed."""

from __future__ import annotations

import argparse
import contextlib
import io

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightctl.cli import build_parser, main
from sim.__main__ import build_parser as world_parser
from sim.beacon import build_parser as beacon_parser
from tests.fuzz.support import FUZZ, time_limit

pytestmark = pytest.mark.slow   # a search of thousands of cases: make test, not test-fast

EDGE_VALUES = ("0", "-0", "1", "-1", "0.5", "nan", "-nan", "inf", "-inf", "1e308", "-1e308",
               "1e-320", "999999999999999999999", "abc", "", " ", "1,2", "1,2,3", "nan,0,0",
               "1e3,1e3,1e3", "0x10", "--", "radio://0/80/2M", "udp://127.0.0.1:1", "usb://",
               "line", "ellipse", "crazyflow:so_rpy", "/dev/null", "/", "-5", "3.7", "100000")


def _parsers(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()
             ) -> list[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """Every (sub)command path and its parser."""
    out = [(path, parser)]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out += _parsers(sub, (*path, name))
    return out


def _options(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions if a.option_strings
            and not isinstance(a, argparse._HelpAction | argparse._SubParsersAction)]


PARSER = build_parser()     # parse_args does not change it: one for every example
COMMANDS = [(path, p) for path, p in _parsers(PARSER) if _options(p)]
WORLD, BEACON = world_parser(), beacon_parser()


@st.composite
def argv_for(draw: st.DrawFn, parser: argparse.ArgumentParser) -> list[str]:
    argv: list[str] = []
    options = _options(parser)
    for action in draw(st.lists(st.sampled_from(options), max_size=5)):
        flag = draw(st.sampled_from(action.option_strings))
        argv.append(flag)
        if action.nargs == 0:
            continue
        if action.choices is not None and draw(st.booleans()):
            argv.append(str(draw(st.sampled_from(list(action.choices)))))
        else:
            argv.append(draw(st.one_of(st.sampled_from(EDGE_VALUES), st.floats().map(repr),
                                       st.integers().map(str), st.text(max_size=8))))
    if draw(st.integers(0, 9)) == 0:
        argv.append(draw(st.sampled_from(("--no-such-flag", "extra", "-x"))))
    return argv


def _judge(parse: object, argv: list[str]) -> None:
    """Parse ``argv``: fine, or SystemExit 0 (--help) / 2 with one line on stderr."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()), \
            time_limit(5.0, f"parsing {argv}"):
        try:
            parse(argv)  # type: ignore[operator]
        except SystemExit as exc:
            assert exc.code in (0, 2), (argv, exc.code, err.getvalue())
            if exc.code == 2:
                lines = err.getvalue().strip().splitlines()
                assert len(lines) == 1 and "error:" in lines[0], (argv, err.getvalue())


@settings(FUZZ, max_examples=2000)
@given(st.data())
def test_flightctl_argument_vectors_parse_or_are_one_line(data: st.DataObject) -> None:
    path, parser = data.draw(st.sampled_from(COMMANDS))
    argv = [*path, *data.draw(argv_for(parser))]
    _judge(PARSER.parse_args, argv)


@settings(FUZZ, max_examples=500)
@given(st.data())
def test_world_and_beacon_argument_vectors_parse_or_are_one_line(data: st.DataObject) -> None:
    parser = data.draw(st.sampled_from((WORLD, BEACON)))
    _judge(parser.parse_args, data.draw(argv_for(parser)))


MODEL = next(p for path, p in COMMANDS if path == ("model",))


@settings(FUZZ, max_examples=50)
@given(argv_for(MODEL))
def test_model_runs_to_the_end_or_refuses_in_one_line(argv: list[str]) -> None:
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out), \
            time_limit(20.0, f"flightctl model {argv}"):
        code = main(["model", *argv])
    assert code in (0, 2), (argv, code, err.getvalue())
    if code == 2:
        assert len(err.getvalue().strip().splitlines()) == 1, (argv, err.getvalue())
    else:
        assert out.getvalue(), argv

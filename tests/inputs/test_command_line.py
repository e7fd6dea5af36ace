"""Command lines: every numeric and endpoint option of every subcommand, found by walking the real
parser, rejects bad values with exit code 2 and ``command line: --option: what is wrong``, and
accepts every value in its range. A few through real subprocesses."""

from __future__ import annotations

import argparse
import contextlib
import io
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from inputs_helpers import check_cli_rejects, palanquin

from palanquin import cli
from palanquin.commands._common import CommandLineError, Endpoints, Number, NumberList

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True)
_ZENOH = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/")
# `latency relay --listen/--target` are plain TCP HOST:PORT of the relay itself, not Zenoh endpoints.
_NOT_ZENOH = {("latency", "relay", "--listen")}


def _walk(parser: argparse.ArgumentParser, prog: tuple[str, ...] = ()):
    """(subcommand words, action) for every option of every (nested) subcommand."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, (*prog, name))
        else:
            yield prog, action


PARSER = cli.build_parser()  # built once (~65 ms): parsing does not change it
ACTIONS = list(_walk(PARSER))
NUMBERS = [(prog, a) for prog, a in ACTIONS if isinstance(a.type, Number)]
ENDPOINTS = [(prog, a) for prog, a in ACTIONS if isinstance(a, Endpoints)]


def _name(case) -> str:
    prog, action = case
    return " ".join([*prog, action.option_strings[-1] if action.option_strings else action.dest])


def test_every_number_and_endpoint_option_is_declared_through_the_shared_types() -> None:
    assert len(NUMBERS) >= 40 and len(ENDPOINTS) >= 10  # the walk found the options
    for prog, action in ACTIONS:
        where = _name((prog, action))
        assert action.type not in (int, float), f"{where}: a raw {action.type.__name__} option"
        if isinstance(action.type, Number):
            assert action.type.le is not None or action.type.lt is not None, where
        if action.dest in ("listen", "connect") and (*prog, action.option_strings[-1]) not in _NOT_ZENOH:
            assert isinstance(action, Endpoints), f"{where}: not checked as a Zenoh endpoint"


@st.composite
def bad_number(draw, number: Number) -> str:
    """Text that ``number`` must reject: not a number, not finite, beyond a bound, not an integer."""
    choices = ["text", "nan", "inf", "-inf", "NaN", "1e999", "", "1,,x", "0x10", " "]  # ("--" is argparse's)
    lo, hi = (number.ge if number.ge is not None else number.gt), (
        number.le if number.le is not None else number.lt)
    delta = draw(st.integers(1, 10**12)) if number.integer else draw(st.floats(1e-6, 1e12))
    if lo is not None:
        choices.append(repr(lo - delta))
        if number.gt is not None:
            choices.append(repr(number.gt))
    choices.append(repr(hi + delta))
    if number.lt is not None:
        choices.append(repr(number.lt))
    if number.integer:
        choices += ["1.5", "2e3", repr(float(hi) + 0.5)]
    text = draw(st.sampled_from(choices))
    if isinstance(number, NumberList) and text.strip(" ,"):
        good = repr(hi)  # a good value before the bad one: every element is checked
        text = draw(st.sampled_from([text, f"{good},{text}"]))
    return text


@st.composite
def bad_endpoint(draw) -> str:
    fixed = ["notanendpoint", "127.0.0.1:7447", "tcp/", "tcp/:7447", "tcp/127.0.0.1:99999",
             "tcp/127.0.0.1:port", "foo/127.0.0.1:7447", "tcp/ho st:1", "tcp/127.0.0.1", "udp/[::1", ""]
    free = draw(st.text(max_size=30).filter(lambda t: not _ZENOH.match(t)))
    return draw(st.sampled_from([*fixed, free]))


def _rejected(argv: list[str], option: str) -> None:
    """Through the real parser: CommandLineError naming ``option``; through cli.main: exit 2."""
    with pytest.raises(CommandLineError) as info:
        PARSER.parse_args(argv)
    assert info.value.file == "command line"
    assert info.value.key == option or info.value.key.startswith(f"{option}["), (argv, str(info.value))
    assert info.value.message.strip()
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert cli.main(argv, PARSER) == 2
    assert f"palanquin: command line: {info.value.key}: " in err.getvalue()
    assert "Traceback" not in err.getvalue()


@SETTINGS
@given(st.data())
def test_bad_numbers_on_every_option_exit_2_naming_the_option(data) -> None:
    prog, action = data.draw(st.sampled_from(NUMBERS), label="option")
    value = data.draw(bad_number(action.type), label="value")
    option = action.option_strings[-1]
    _rejected([*prog, f"{option}={value}"], option)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.data())
def test_bad_endpoints_on_every_option_exit_2_naming_the_option(data) -> None:
    prog, action = data.draw(st.sampled_from(ENDPOINTS), label="option")
    value = data.draw(bad_endpoint(), label="value")
    option = action.option_strings[-1]
    _rejected([*prog, f"{option}={value}"], option)


@SETTINGS
@given(st.data())
def test_every_value_in_range_is_accepted(data) -> None:
    _, action = data.draw(st.sampled_from(NUMBERS), label="option")
    n: Number = action.type
    lo = n.ge if n.ge is not None else n.gt
    hi = n.le if n.le is not None else n.lt
    if n.integer:
        value = data.draw(st.integers(int(lo) + (n.gt is not None), int(hi) - (n.lt is not None)))
    else:
        value = data.draw(st.floats(lo, hi, exclude_min=n.gt is not None, exclude_max=n.lt is not None))
    text = str(value) if n.integer else repr(value)
    got = n(text)
    assert (got == [value]) if isinstance(n, NumberList) else (got == value)


@pytest.mark.parametrize("text", ["tcp/127.0.0.1:7447", "tcp/0.0.0.0:0", "udp/[::1]:7446",
                                  "tls/router.lab:7447",
                                  "unixsock-stream//tmp/zenoh.sock", "tcp/192.168.10.2:7447#iface=wlan0"])
def test_good_endpoints_are_accepted(text: str) -> None:
    args = cli.parse(["agent", "--scenario", "formation_acquisition", "--robot", "r1", "--listen", text,
                      "--connect", text])
    assert args.listen == [text] and args.connect == [text]


# -- real processes: the command lines ----------------------------------------------------------
@pytest.mark.parametrize(("argv", "where"), [
    (["run", "formation_acquisition", "--duration", "nan", "--out", "OUT"],
     "command line: --duration: must be finite"),
    (["agent", "--scenario", "formation_acquisition", "--robot", "r1", "--listen", "notanendpoint"],
     "command line: --listen[0]: must be a Zenoh endpoint"),
    (["swarm", "formation_acquisition", "--timeout", "-5", "--out", "OUT"],
     "command line: --timeout: must be > 0"),
])
def test_bad_command_lines_exit_2_without_traceback_in_a_real_process(tmp_path, argv, where) -> None:
    out = tmp_path / "out"
    check_cli_rejects(palanquin(*[str(out) if a == "OUT" else a for a in argv]), where)
    assert not out.exists()  # nothing started, nothing written

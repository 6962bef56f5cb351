"""The command line's option helpers: dataclass fields as options (with their help from the
docstring), and the argument types that name what they accept.

Layer: cli (the top: wires every layer together, each imported inside its subcommand).
"""

from __future__ import annotations

import argparse


class Parser(argparse.ArgumentParser):
    """An ArgumentParser that takes no abbreviated options: `--num-env 64` once silently meant
    `--num-envs`, so a mistyped flag that happens to be a prefix must be an error, not a guess.
    Subcommands' parsers are of the parser's own class, so they inherit it.

    A rejected command line prints two lines, not argparse's usage (30 lines for `train`): where
    the options are listed, then the error with the closest option or choice (`did you mean
    --num-envs?`). The error stays the last line, as argparse has it; exit code 2 as argparse's."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def parse_args(self, args=None, namespace=None):
        # argparse reports a subcommand's unknown options from the top parser, whose options are
        # not the ones mistyped: the innermost subcommand's parser reports them instead.
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            innermost_parser(self, parsed).error(f"unrecognized arguments: {' '.join(extras)}")
        return parsed

    def error(self, message):
        guess = closest_guess(message, option_strings(self))
        hint = f"; did you mean {guess}?" if guess else ""
        self.exit(2, f"run `{self.prog} --help` for the options\n{self.prog}: error: {message}{hint}\n")


def innermost_parser(parser: argparse.ArgumentParser, namespace) -> argparse.ArgumentParser:
    """The parser of the deepest subcommand `namespace` was read with (`door-rl detect dataset`'s)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            chosen = action.choices.get(getattr(namespace, action.dest, None) or "")
            if chosen is not None:
                return innermost_parser(chosen, namespace)
    return parser


def option_strings(parser: argparse.ArgumentParser) -> list[str]:
    return [s for action in parser._actions for s in action.option_strings if s.startswith("--")]


def closest_guess(message: str, options: list[str]) -> str | None:
    """The option or choice closest to what an argparse error `message` rejects: an unrecognized
    `--flag` among `options`, or an invalid choice among the choices the message lists; None when
    nothing is close (difflib's ratio of at least 0.6)."""
    import difflib
    import re

    if message.startswith("unrecognized arguments:"):
        for token in message.split(":", 1)[1].split():
            if token.startswith("--"):  # compared without the dashes, which every option shares
                names = {option.lstrip("-"): option for option in options}
                close = difflib.get_close_matches(token.split("=", 1)[0].lstrip("-"), list(names), n=1)
                if close:
                    return names[close[0]]
        return None
    choice = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
    if choice:
        close = difflib.get_close_matches(choice.group(1), re.findall(r"'([^']*)'", choice.group(2)), n=1)
        return repr(close[0]) if close else None
    return None


def field_help(cls) -> dict[str, str]:
    """Per-field help from a dataclass's "Attributes:" docstring section (one source for docs and --help)."""
    helps: dict[str, str] = {}
    for base in reversed(cls.__mro__[:-1]):  # inherited fields (OnPolicyConfig's) first
        if base.__doc__ and "Attributes:" in base.__doc__:
            helps.update(field_help_of(base.__doc__))
    return helps


def field_help_of(docstring: str) -> dict[str, str]:
    import re

    doc = docstring.split("Attributes:", 1)
    helps: dict[str, str] = {}
    if len(doc) < 2:
        return helps
    current = None
    for line in doc[1].splitlines():
        m = re.match(r"^\s{4,8}([a-z_][a-z0-9_, ]*):\s*(.*)$", line)
        if m:
            current = [n.strip() for n in m.group(1).split(",")]
            for n in current:
                helps[n] = m.group(2).strip()
        elif current and line.strip():
            for n in current:
                helps[n] += " " + line.strip()
    return helps


def add_dataclass_args(parser, cls, skip=(), renames=None) -> None:
    """One --option per field of a frozen config dataclass, typed from its default."""
    import dataclasses

    renames = renames or {}
    helps = field_help(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        flag = "--" + renames.get(f.name, f.name).replace("_", "-")
        default = f.default
        text = helps.get(f.name, "") + f" (default {default})"
        if isinstance(default, bool):
            parser.add_argument(flag, dest=f.name, type=parse_bool, default=None, metavar="BOOL", help=text)
        elif isinstance(default, tuple):
            kind = float if any(isinstance(v, float) for v in default) else int
            parser.add_argument(flag, dest=f.name, type=tuple_parser(kind), default=None,
                                metavar="X,X,..." if kind is float else "N,N,...", help=text)
        elif isinstance(default, int):  # counts and step counts: 2e6 as well as 2000000
            parser.add_argument(flag, dest=f.name, type=whole_number, default=None, metavar="N", help=text)
        else:
            parser.add_argument(flag, dest=f.name, type=type(default), default=None, help=text)


def parse_bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def whole_value(text: str) -> int:
    """An integer written as one (`100000`, `20_000_000`) or as an integer-valued number in
    scientific notation (`1e5`, `2E6`); ValueError for anything else (`1.5`, `inf`, `many`).
    Parsed as a decimal, not a float, so that large counts stay exact."""
    from decimal import Decimal, InvalidOperation

    try:
        return int(text)
    except ValueError:
        pass
    try:
        value = Decimal(text.strip())
    except InvalidOperation:
        raise ValueError(f"expected a whole number (like 100000 or 1e5), got {text!r}") from None
    if not value.is_finite() or value != value.to_integral_value():
        raise ValueError(f"expected a whole number (like 100000 or 1e5), got {text!r}")
    return int(value)


def whole_number(text: str) -> int:
    """argparse type of a count: `whole_value`, its error named with the option by argparse."""
    try:
        return whole_value(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def tuple_parser(kind):
    """argparse type: comma-separated values of `kind` (int or float) -> tuple."""
    what = "integers" if kind is int else "numbers"
    value_of = whole_value if kind is int else kind

    def parse(text: str) -> tuple:
        try:
            return tuple(value_of(v) for v in text.split(",") if v.strip())
        except ValueError as err:
            raise argparse.ArgumentTypeError(f"expected comma-separated {what}, got {text!r}") from err

    return parse


def picked(args, cls) -> dict:
    import dataclasses

    return {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)
            if getattr(args, f.name, None) is not None}


def positive_int(text: str) -> int:
    value = whole_number(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def approach_distance(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a distance in metres, got {text!r}") from None
    if not 1.5 <= value <= 4.0:
        raise argparse.ArgumentTypeError(f"must lie in [1.5, 4] m, got {value:g}")
    return value


def algo_in(argv) -> str:
    """The learner named on the command line (`--algo NAME` or `--algo=NAME`), for its options."""
    argv = list(argv)
    for i, a in enumerate(argv):
        if a == "--algo" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--algo="):
            return a.split("=", 1)[1]
    return "ppo"

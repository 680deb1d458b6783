"""The `stage-sumo` command line: one entry point, one sub-command per job.

`score` and `train` belong to the `scoring` and `training` packages; they are
handed the rest of the command line untouched so each part keeps its own
argument parser (and `python -m scoring` works on its own).
"""

from __future__ import annotations

import argparse
import sys

EXAMPLES = """\
examples:
  stage-sumo collect --driver aggressive --scenario all --episodes 20 --out data/
  stage-sumo score data/ --pairs 50000 --out pairs/
  stage-sumo train data/ --pairs pairs/pairs.parquet --out ckpt/
  stage-sumo drive --style 0.8
"""


def _delegate(name: str, argv: list[str]) -> int:
    """Run a sub-command owned by another package (imported lazily: torch is slow to import)."""
    if name == "score":
        from scoring.cli import main as sub_main
    elif name == "train":
        from training.cli import main as sub_main
    else:  # pragma: no cover - guarded by the caller
        raise KeyError(name)
    return sub_main(argv, prog=f"stage-sumo {name}")


DELEGATED = ("score", "train")


class OneLineErrorParser(argparse.ArgumentParser):
    """Usage mistakes print one line (with a pointer to --help), not the whole usage block."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="stage-sumo",
        description="Style-controllable driving (STAGE) on Eclipse SUMO.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineErrorParser)
    for name, help_text in (
        ("score", "label preference pairs with the rule scorer (see `stage-sumo score --help`)"),
        ("train", "train a STAGE policy (see `stage-sumo train --help`)"),
    ):
        sub.add_parser(name, help=help_text, add_help=False)
    from stage_sumo import commands

    commands.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in DELEGATED:
        return _delegate(argv[0], argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    from stage_sumo.errors import UserError

    try:
        return int(args.func(args) or 0)
    except UserError as err:
        print(f"stage-sumo {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"stage-sumo {args.command}: interrupted", file=sys.stderr)
        return 130


def console_main() -> None:
    """The `stage-sumo` executable: `main`, then an exit that skips the interpreter's teardown.

    Why: a command that imported torch, numba, scipy and matplotlib spent ~1.4 s after its last
    line freeing modules one by one (measured on `eval`), time a user waits for and nothing needs.
    What an exit must do still happens: every file is written and closed by then (temp file +
    rename), the atexit handlers run (Ray's shutdown, pygame's, logging's), the streams are flushed.
    `main` itself returns normally, for callers in the same process (the tests).
    """
    code = main()
    import atexit
    import os

    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    console_main()

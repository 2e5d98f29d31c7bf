"""Argument types for the experiment modules' command lines: a bad value is an argparse error
naming the option and the value, raised before any work starts (and before any output
directory is made)."""

from __future__ import annotations

import argparse
from pathlib import Path

from probgrasp import cli


# The same integer types as the package's command line.
positive_int = cli.positive_int
nonnegative_int = cli.non_negative_int
method_spec = cli.method_spec


def positive_int_list(text: str) -> list[int]:
    """``"100,300"`` -> ``[100, 300]``; every entry an int >= 1."""
    items = [item.strip() for item in text.split(",")]
    if not text.strip() or any(not item for item in items):
        raise argparse.ArgumentTypeError(f"must be a comma-separated list of ints >= 1, got {text!r}")
    try:
        return [positive_int(item) for item in items]
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be a comma-separated list of ints >= 1, got {text!r}") from None


def choice_list(known: tuple[str, ...]):
    """A comma-separated list of names out of ``known``."""
    def parse(text: str) -> list[str]:
        items = [item.strip() for item in text.split(",")]
        unknown = [item for item in items if item not in known]
        if not text.strip() or unknown:
            raise argparse.ArgumentTypeError(f"unknown {unknown or [text]}; known: {', '.join(known)}")
        return items
    return parse


def output_dir(text: str) -> Path:
    """A directory to write into: not an existing file, and no file where a parent should be.
    Not created here: the run creates it when it writes its first result."""
    if not text:
        raise argparse.ArgumentTypeError("must be a directory path, got ''")
    path = Path(text)
    for candidate in (path, *path.parents):
        if candidate.exists():
            if not candidate.is_dir():
                raise argparse.ArgumentTypeError(f"{candidate} is a file, not a directory" + ("" if candidate == path else f" (in {path})"))
            break
    return path


def object_name(text: str) -> str:
    from probgrasp.sim.objects import OBJECTS

    if text not in OBJECTS:
        raise argparse.ArgumentTypeError(f"unknown object {text!r}; known: {', '.join(OBJECTS)}")
    return text


def uncertainty_levels(text: str) -> str:
    """A comma-separated list of prior levels (``probgrasp.priors.PRIORS``: small, large,
    very_large), returned as given."""
    from probgrasp.priors import PRIORS

    choice_list(tuple(PRIORS))(text)
    return text

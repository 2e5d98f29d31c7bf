"""Argument types for the experiment modules' command lines: a bad value is an argparse error
naming the option and the value, raised before any work starts (and before any output
directory is made)."""

from __future__ import annotations

import argparse

from probgrasp import cli


# The same types as the package's command line.
positive_int = cli.positive_int
nonnegative_int = cli.non_negative_int
method_spec = cli.method_spec
seed = cli.seed  # an int in [0, 2**32 - 1]
output_dir = cli.directory  # writable, no file in the way; created by the run when it writes its first result
existing_dir = cli.existing_directory  # a directory to read from (models), which must exist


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

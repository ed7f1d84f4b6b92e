"""Argument types the subcommands share."""

import argparse

from wmrslip.config.scenario import MAX_DURATION


def seconds(text: str) -> float:
    """A positive duration argument, at most MAX_DURATION s."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not 0 < x <= MAX_DURATION:
        raise argparse.ArgumentTypeError(f"expected 0 < seconds <= {MAX_DURATION:g}, got {text}")
    return x

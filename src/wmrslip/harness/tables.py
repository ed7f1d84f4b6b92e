"""Text of the command reports: one number format and one Markdown table."""


def fmt(x, spec: str = ".4g") -> str:
    """A number for a table; "-" for a value that does not exist (None)."""
    return "-" if x is None else format(x, spec)


def markdown_table(header, rows) -> list[str]:
    """The lines of a Markdown table: header, separator, one line per row."""
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows])
